"""Tests of the light data model: values and rejected input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from localillum.errors import BadInputError
from localillum.shading.lights import (
    AmbientLight,
    Attenuation,
    DirectionalLight,
    PointLight,
    SpotLight,
)


def test_defaults_follow_mitsuba_and_design():
    s = SpotLight([0, 0, 0], [0, 0, 2], [1, 1, 1])
    assert s.cutoff_angle == 20 and s.beam_width == 15  # Mitsuba: beam = 0.75 cutoff
    assert s.direction.tolist() == [0, 0, 1]  # normalized
    assert PointLight([0, 0, 0], 1.0).attenuation.is_inverse_square
    assert SpotLight([0, 0, 0], [0, 0, 1], 1, falloff="cosine", cutoff_angle=180).has_cone is False


def test_attenuation_formula():
    att = Attenuation(1.0, 0.5, 0.25)
    assert att(2.0) == pytest.approx(1 / 3)  # 1 / (1 + 0.5*2 + 0.25*4)


BAD = [
    # (constructor, kwargs, words the message must contain)
    (
        PointLight,
        dict(position=[0, 0, math.nan], intensity=1, name="key"),
        ["key", "position", "nan"],
    ),
    (PointLight, dict(position=[0, 0, 0], intensity=[1, -1, 1], name="key"), ["intensity", "-1"]),
    (PointLight, dict(position=[0, 0, 0], intensity=math.inf), ["intensity", "inf"]),
    (PointLight, dict(position=[0, 0, 0], intensity=1, attenuation=(0, 0, 0)), ["(0, 0, 0)"]),
    (PointLight, dict(position=[0, 0, 0], intensity=1, attenuation=(-1, 0, 1)), ["constant", "-1"]),
    (
        SpotLight,
        dict(position=[0, 0, 0], direction=[0, 0, 1], intensity=1, cutoff_angle=200),
        ["cutoff_angle", "200"],
    ),
    (
        SpotLight,
        dict(position=[0, 0, 0], direction=[0, 0, 1], intensity=1, cutoff_angle=-5),
        ["cutoff_angle", "-5"],
    ),
    (
        SpotLight,
        dict(
            position=[0, 0, 0], direction=[0, 0, 1], intensity=1, falloff="cosine", cutoff_angle=120
        ),
        ["cutoff_angle", "120", "180"],
    ),
    (
        SpotLight,
        dict(
            position=[0, 0, 0],
            direction=[0, 0, 1],
            intensity=1,
            exponent=-2,
            falloff="cosine",
            cutoff_angle=30,
        ),
        ["exponent", "-2"],
    ),
    (SpotLight, dict(position=[0, 0, 0], direction=[0, 0, 0], intensity=1), ["direction", "zero"]),
    (
        SpotLight,
        dict(position=[0, 0, 0], direction=[0, 0, 1], intensity=1, beam_width=30),
        ["beam_width", "30"],
    ),
    (
        DirectionalLight,
        dict(direction=[0, 0, -1], irradiance=[math.nan] * 3, name="sun"),
        ["sun", "irradiance"],
    ),
    (AmbientLight, dict(radiance=-1), ["radiance", "-1"]),
]


@pytest.mark.parametrize("cls,kwargs,words", BAD)
def test_bad_parameters_are_rejected_with_a_clear_message(cls, kwargs, words):
    with pytest.raises(BadInputError) as e:
        cls(**kwargs)
    msg = str(e.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_extreme_but_valid_values_are_accepted():
    assert SpotLight([0, 0, 0], [0, 0, 1], 1, falloff="cosine", cutoff_angle=0).cutoff_angle == 0
    assert SpotLight([0, 0, 0], [0, 0, 1], 1, cutoff_angle=180).cutoff_angle == 180
    assert np.all(PointLight([0, 0, 0], 0).intensity == 0)
