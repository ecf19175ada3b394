"""Every numeric tolerance in one place, each with the reason for its value.

Relative tolerances are fractions of the groom's size (the diagonal of the guides' bounding
box, :attr:`hairtool.curves.Groom.size`) or of a curve's length, so that a groom in
centimetres and the same groom in metres give the same findings.
"""

#: A strand (or segment) shorter than this fraction of the groom size is "zero-length"; float32 rounding
#: of coordinates around 1e5 is ~1e-2 absolute, i.e. ~1e-7 of a 1e5-sized groom, so 1e-5 is
#: above rounding noise and far below any real hair (3 microns on a 30 cm head). Segments are
#: measured on the points as authored (world space), so the end points that reading a pinned curve
#: repeats are never "zero-length segments" (``hairtool.validate._check_segments``).
ZERO_LENGTH_REL = 1e-5

#: A strand shorter than this fraction of the *median* strand length is "near-zero": the
#: TressFX bear has 270 strands below 1 % of its median, which are real modelling leftovers.
NEAR_ZERO_LENGTH_REL = 0.01

#: Two guides whose points all agree to this fraction of the groom size are duplicates.
DUPLICATE_REL = 1e-6

#: A root farther than this fraction of the groom size from the scalp surface is "off the
#: scalp" (outside) or "inside the scalp" (behind the surface). 1 % of the bounding box
#: diagonal is ~3 mm on a 30 cm head: more than mesh tessellation error, less than a hair's
#: visible float.
ROOT_OFF_SCALP_REL = 0.01

#: A scalp triangle whose area is below this fraction of the mean triangle area (or whose
#: smallest altitude is below ``DEGENERATE_TRIANGLE_REL`` of its longest edge) is degenerate.
DEGENERATE_TRIANGLE_REL = 1e-6

#: How many example elements a finding lists (the count is always complete).
MAX_EXAMPLES = 5

#: float32 spacing at the groom's largest coordinate above this fraction of the median strand
#: length is reported: a strand then has fewer than 1000 distinct positions along it.
FLOAT32_RESOLUTION_REL = 1e-3
