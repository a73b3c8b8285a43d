"""The local-model material of a shape: validated on construction."""

from __future__ import annotations

import math

import pytest

from localillum.errors import BadInputError
from localillum.scene.materials import ShapeMaterial


def material(**kw) -> ShapeMaterial:
    args = dict(
        shape_id="ball",
        bsdf_id="red",
        bsdf_type="blinnphong",
        lobe="blinn-phong",
        k_s=[0.2] * 3,
        alpha=30.0,
        two_sided=False,
        mapped_from="exact (plugin)",
    )
    return ShapeMaterial(**{**args, **kw})


BAD = [
    # (kwargs, words the message must contain)
    (dict(alpha=-1), ["ball", "red", "exponent", "-1"]),
    (dict(alpha=math.nan), ["exponent", "nan"]),
    (dict(alpha=math.inf), ["exponent", "inf"]),
    (dict(k_s=[0.5, math.nan, 0.5]), ["specular_reflectance", "nan"]),
    (dict(k_s=-0.1), ["specular_reflectance", "-0.1"]),
    (dict(lobe="cook-torrance"), ["lobe", "cook-torrance"]),
]


@pytest.mark.parametrize("kwargs,words", BAD)
def test_bad_parameters_are_rejected_with_a_clear_message(kwargs, words):
    with pytest.raises(BadInputError) as e:
        material(**kwargs)
    msg = str(e.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_extreme_but_valid_values_are_accepted():
    assert material(alpha=0).alpha == 0 and material(alpha=1e4).alpha == 1e4
    assert material(k_s=0).has_specular is False
    assert material(k_s=[0, 0, 0.1]).has_specular is True
