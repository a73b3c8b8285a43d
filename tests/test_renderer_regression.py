"""Accuracy regressions of the renderer through localillum's own pytest
plugin (localillum/pytest_plugin.py), as a user's CI would write them: the
renders are compared with baseline EXRs in tests/baselines/; a failure
writes actual, baseline and error images and names their folder.

The baselines were made with ``--localillum-update`` from renders that pass
the implementation check against Mitsuba (tests/test_validation_*.py); to
accept an intended change, rerun with ``--localillum-update`` and commit.
"""

from __future__ import annotations

import pytest

import localillum as li

#: a deterministic render regresses by far less than a just-noticeable
#: difference; these bounds are ~1000× above the run-to-run noise (float32)
TIGHT = {"delta_e2000_mean": 1e-3, "delta_e2000_worst_feature": 1e-2, "flip_mean": 1e-3}


@pytest.fixture(scope="module")
def spheres():
    return li.load("builtin:spheres")


@pytest.mark.parametrize("shading", ["phong", "gouraud", "flat"])
def test_spheres(spheres, shading, localillum_image_regression):
    img = li.render(spheres, shading=shading, shadows=True, resolution="64x43")
    localillum_image_regression.check(img, tolerances=TIGHT)
