"""An image regression test as a localillum user writes it in their own CI.

Run it (from this folder) once with ``--localillum-update`` to store the
baseline (``baselines/test_user_regression/test_spheres_phong.exr``; commit
it), then plain ``pytest``: a change of the render beyond the tolerances
fails, naming the metrics and the folder with actual, baseline and error
images.
"""

import pytest

import localillum as li


@pytest.fixture(scope="module")
def scene():
    return li.load("builtin:spheres")


def test_spheres_phong(scene, localillum_image_regression):
    img = li.render(scene, shading="phong", shadows=True, resolution="48x32")
    localillum_image_regression.check(img)


def test_spheres_gouraud_within_a_looser_tolerance(scene, localillum_image_regression):
    localillum_image_regression.check(
        lambda: li.render(scene, shading="gouraud", resolution="48x32"),
        tolerances={"delta_e2000_mean": 0.5, "flip_mean": 0.02},
    )
