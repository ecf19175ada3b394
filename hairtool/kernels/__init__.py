"""hairtool's numba kernels (one concept per module; wrappers in the modules above).

Importing the package puts hairtool's cache locator first in numba's list before any kernel is
defined, so every kernel here is cached in a folder keyed by all of these sources, the numba
version and the CPU (:mod:`hairtool.cache`): an edit of a helper that a kernel inlines from another
module gives a fresh compile without any hand-kept stamp.
"""

from hairtool.cache import install as _install_cache

_install_cache()
