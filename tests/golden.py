"""Golden-file comparisons for tests (arrays in ``tests/golden/*.npz``).

Compare: ``assert_golden("name", {"points": arr, ...}, rtol=..., atol=..., regen=regen_golden)``.
A missing golden file fails the test (it is never created silently). To regenerate every
golden file from the current code, run::

    python -m pytest --regen-golden

and review the diff (``git diff --stat tests/golden``) before committing it. On a mismatch the
current arrays are written to ``tests/_failures/NAME.npz`` beside the reference for inspection.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).resolve().parent / "golden"
FAILURES = Path(__file__).resolve().parent / "_failures"


def assert_golden(name: str, arrays: dict[str, np.ndarray], *, rtol: float, atol: float, regen: bool) -> None:
    """Compare ``arrays`` to ``tests/golden/NAME.npz`` within ``rtol``/``atol`` (shapes exact)."""
    path = GOLDEN / f"{name}.npz"
    if regen:
        GOLDEN.mkdir(exist_ok=True)
        np.savez_compressed(path, **{k: np.asarray(v) for k, v in arrays.items()})
        return
    assert path.exists(), f"{path} missing: regenerate with `python -m pytest --regen-golden`"
    ref = np.load(path)
    problems = []
    if set(ref.files) != set(arrays):
        problems.append(f"keys differ: golden {sorted(ref.files)} vs now {sorted(arrays)}")
    for key in sorted(set(ref.files) & set(arrays)):
        now, want = np.asarray(arrays[key]), ref[key]
        if now.shape != want.shape:
            problems.append(f"{key}: shape {now.shape} vs golden {want.shape}")
        elif not np.allclose(now, want, rtol=rtol, atol=atol, equal_nan=True):
            err = np.abs(now.astype(np.float64) - want).max()
            problems.append(f"{key}: max abs difference {err:.3g} over rtol={rtol:g}, atol={atol:g}")
    if problems:
        FAILURES.mkdir(exist_ok=True)
        np.savez_compressed(FAILURES / f"{name}.npz", **{k: np.asarray(v) for k, v in arrays.items()})
        raise AssertionError(f"golden {name}: " + "; ".join(problems) + f" (current arrays in {FAILURES})")
