"""``localillum diff A.exr B.exr``: metrics table, error maps, tolerances, exit codes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from localillum.commands import main
from localillum.outputs.exr import read_exr, write_exr
from localillum.validation.metrics import ALL_METRICS

H, W = 6, 9  # non-square: a transposition would show

# A = B + 0.1 in every channel of every pixel, B = 0.5: hand-computed values
# RMSE = sqrt(mean(0.1²)) = 0.1
# relMSE = 0.1² / (0.5² + 0.01) = 0.01 / 0.26
SHIFT, BASE = 0.1, 0.5
RMSE_SHIFT = 0.1
RELMSE_SHIFT = 0.01 / 0.26
#: float32 storage of 0.5 and 0.6 [relative]
F32 = 1e-6


def _pair(tmp_path: Path):
    b = np.full((H, W, 3), BASE, np.float32)
    a = b + np.float32(SHIFT)
    pa = write_exr(tmp_path / "a.exr", {"beauty": a, "depth": np.ones((H, W))})
    pb = write_exr(tmp_path / "b.exr", {"beauty": b, "depth": np.ones((H, W))})
    return pa, pb


def _rows(out: str) -> dict[str, float]:
    rows = {}
    for line in out.splitlines()[2:]:
        name, value, *_ = line.split()
        rows[name] = float(value)
    return rows


def _table(out: str) -> dict[str, float]:
    """The metric rows (not the means, the bias or ꟻLIP's pooled statistics)."""
    return {k: v for k, v in _rows(out).items() if k in ALL_METRICS}


def test_identical_images_are_zero_and_exit_0(tmp_path, capsys):
    pa, _ = _pair(tmp_path)
    assert (
        main(["diff", str(pa), str(pa), "--tolerance", "rmse=0", "--tolerance", "flip_mean=0"]) == 0
    )
    rows = _rows(capsys.readouterr().out)
    errors = {k: v for k, v in rows.items() if not k.startswith("mean_")}
    flip = {f"flip_{k}" for k in ("weighted_median", "weighted_q1", "weighted_q3")}
    flip |= {f"flip_{k}" for k in ("median", "q1", "q3", "min", "max")}
    assert set(errors) == (set(ALL_METRICS) - {"ztest_pass_fraction", "mean_ratio"}) | flip
    assert all(v == 0 for v in errors.values()), rows
    assert rows["mean_a"] == rows["mean_b"] == pytest.approx(BASE + SHIFT)
    assert rows["mean_ratio"] == 1


def test_hand_computed_values(tmp_path, capsys):
    pa, pb = _pair(tmp_path)
    assert main(["diff", str(pa), str(pb)]) == 0  # no tolerance: a report, exit 0
    rows = _table(capsys.readouterr().out)
    assert rows["rmse"] == pytest.approx(RMSE_SHIFT, rel=F32)
    assert rows["relmse"] == pytest.approx(RELMSE_SHIFT, rel=1e-5)  # 6 printed digits
    assert rows["delta_e2000_mean"] > 0 and rows["flip_mean"] > 0


def test_tolerance_exceeded_exits_1_and_names_the_metric(tmp_path, capsys):
    pa, pb = _pair(tmp_path)
    assert main(["diff", str(pa), str(pb), "--tolerance", "rmse=0.05"]) == 1
    cap = capsys.readouterr()
    assert "EXCEEDED" in cap.out and "rmse" in cap.err
    # the same bound just above the measured value passes
    assert main(["diff", str(pa), str(pb), "--tolerance", "rmse=0.1001"]) == 0


def test_error_map_file(tmp_path):
    pa, pb = _pair(tmp_path)
    err = tmp_path / "err.exr"
    assert main(["diff", str(pa), str(pb), "-o", str(err)]) == 0
    layers, attrs = read_exr(err)
    assert {"abs_diff", "delta_e", "flip"} <= set(layers)
    a, b = read_exr(pa)[0]["beauty"], read_exr(pb)[0]["beauty"]
    np.testing.assert_array_equal(layers["abs_diff"], np.abs(a - b))
    assert attrs["localillum.diff.rmse"] == pytest.approx(RMSE_SHIFT, rel=F32)


def test_non_colour_layer_gets_pixel_metrics_only(tmp_path, capsys):
    pa, pb = _pair(tmp_path)
    assert main(["diff", str(pa), str(pb), "--layer", "depth"]) == 0
    rows = _table(capsys.readouterr().out)
    assert set(rows) == {"rmse", "relmse", "smape", "mean_ratio"} and rows["rmse"] == 0


def test_ztest_when_the_reference_has_a_variance_layer(tmp_path, capsys):
    rng = np.random.default_rng(7)
    ref = rng.random((H, W, 3)).astype(np.float32)
    var = np.full((H, W, 3), 1e-2, np.float32)  # variance of the mean
    pb = write_exr(tmp_path / "ref.exr", {"beauty": ref, "variance": var})
    near = write_exr(tmp_path / "near.exr", {"beauty": ref + 0.01})  # z = 0.1: passes
    far = write_exr(tmp_path / "far.exr", {"beauty": ref + 2.0})  # z = 20: fails
    tol = ["--tolerance", "ztest_pass_fraction=0.9975"]
    assert main(["diff", str(near), str(pb), *tol]) == 0
    assert _table(capsys.readouterr().out)["ztest_pass_fraction"] == 1.0
    assert main(["diff", str(far), str(pb), *tol]) == 1
    assert _table(capsys.readouterr().out)["ztest_pass_fraction"] == 0.0


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--layer", "nosuch"], "no layer 'nosuch'"),
        (["--tolerance", "psnr=3"], "unknown metric 'psnr'"),
        (["--tolerance", "rmse"], "expected METRIC=VALUE"),
        (["--tolerance", "rmse=abc"], "not a number"),
        (["--tolerance", "rmse=-1"], "finite and >= 0"),
        (["--tolerance", "ztest_pass_fraction=0.9"], "no variance layer"),
        (["-o", "err.png"], "must end in .exr"),
    ],
)
def test_bad_input_exits_2(tmp_path, capsys, extra, needle):
    pa, pb = _pair(tmp_path)
    extra = [str(tmp_path / x) if x.endswith(".png") else x for x in extra]
    assert main(["diff", str(pa), str(pb), *extra]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "err.png").exists()


def test_different_sizes_and_missing_files_exit_2(tmp_path, capsys):
    pa, _ = _pair(tmp_path)
    small = write_exr(tmp_path / "small.exr", {"beauty": np.zeros((3, 4, 3))})
    assert main(["diff", str(pa), str(small)]) == 2
    err = capsys.readouterr().err
    assert "a.exr is 9x6 but" in err and "small.exr is 4x3" in err
    assert main(["diff", str(pa), str(tmp_path / "missing.exr")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "junk.exr").write_bytes(b"not an exr")
    assert main(["diff", str(tmp_path / "junk.exr"), str(pa)]) == 2


@pytest.fixture(scope="module")
def two_renders(tmp_path_factory):
    d = tmp_path_factory.mktemp("renders")
    common = ["--resolution", "48x32"]
    for name, shading in (("phong", "phong"), ("phong2", "phong"), ("flat", "flat")):
        argv = ["render", "builtin:spheres", "-o", str(d / f"{name}.exr"), "--shading", shading]
        assert main(argv + common) == 0
    return d


def test_diff_of_two_renders(two_renders, capsys):
    """The must-show of issue 14: identical renders → 0; different with a tight
    tolerance → 1."""
    d = two_renders
    assert main(["diff", str(d / "phong.exr"), str(d / "phong2.exr"), "--tolerance", "rmse=0"]) == 0
    same = _table(capsys.readouterr().out)
    assert same.pop("mean_ratio") == 1  # the bias of identical images
    assert all(v == 0 for v in same.values())
    tight = ["--tolerance", "delta_e2000_mean=0.5"]
    assert main(["diff", str(d / "flat.exr"), str(d / "phong.exr"), *tight]) == 1
    rows = _table(capsys.readouterr().out)
    assert rows["delta_e2000_mean"] > 0.5 and rows["rmse"] > 0


# ------------------------------------------------------------------ round 3: imgtool / ꟻLIP level

#: 8-bit sRGB code 188 decodes to linear (188/255 + 0.055)/1.055)^2.4 (IEC 61966-2-1)
SRGB_188_LINEAR = ((188 / 255 + 0.055) / 1.055) ** 2.4


def _png(path: Path, value: int, shape=(H, W)) -> Path:
    from PIL import Image as PILImage

    PILImage.fromarray(np.full((*shape, 3), value, np.uint8)).save(path)
    return path


def test_png_inputs_are_srgb_decoded_to_linear(tmp_path, capsys):
    a, b = _png(tmp_path / "a.png", 188), _png(tmp_path / "b.png", 188)
    assert main(["diff", str(a), str(b), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    # decoded, not the code value 188/255 = 0.737
    assert data["stats"]["mean_a"] == pytest.approx(SRGB_188_LINEAR, rel=1e-5)
    assert data["metrics"]["delta_e2000_mean"] == 0 and data["stats"]["mean_ratio"] == 1


def test_radiance_hdr_input_matches_the_exr(tmp_path, capsys):
    import mitsuba as mi

    pa, pb = _pair(tmp_path)
    layers, _ = read_exr(pb)
    hdr = tmp_path / "b.hdr"
    mi.Bitmap(layers["beauty"].astype(np.float32)).write(str(hdr))
    assert main(["diff", str(pa), str(hdr), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    # RGBE keeps 8 mantissa bits: 0.5 is exact
    assert data["stats"]["mean_b"] == pytest.approx(BASE, rel=1e-6)
    assert data["metrics"]["rmse"] == pytest.approx(RMSE_SHIFT, rel=1e-5)


def test_json_to_a_file_has_flip_statistics_and_histogram(tmp_path, capsys):
    pa, pb = _pair(tmp_path)
    out = tmp_path / "d.json"
    assert main(["diff", str(pa), str(pb), "--json", str(out)]) == 0
    assert "rmse" in capsys.readouterr().out  # the table still goes to stdout
    data = json.loads(out.read_text())
    fl = data["flip"]
    assert sum(fl["histogram"]["counts"]) == H * W and len(fl["histogram"]["edges"]) == 101
    assert fl["min"] <= fl["q1"] <= fl["median"] <= fl["q3"] <= fl["max"]
    assert data["stats"]["mean_ratio"] == pytest.approx((BASE + SHIFT) / BASE, rel=F32)


def test_flip_weighted_percentiles_hand_computed():
    from localillum.api import flip_statistics

    # values 1, 2, 3, 4 (sum 10): cumulative shares 0.1, 0.3, 0.6, 1.0
    st = flip_statistics(np.array([[0.4, 0.1], [0.3, 0.2]]))
    assert st["weighted_q1"] == 0.2  # first value whose share reaches 0.25
    assert st["weighted_median"] == 0.3  # 0.6 >= 0.5
    assert st["weighted_q3"] == 0.4
    assert st["median"] == pytest.approx(0.25) and st["mean"] == pytest.approx(0.25)


def test_crop_compares_only_the_rectangle(tmp_path, capsys):
    b = np.full((H, W, 3), BASE, np.float32)
    a = b.copy()
    a[:, W // 2 :] += SHIFT  # only the right half differs
    pa = write_exr(tmp_path / "a.exr", {"beauty": a})
    pb = write_exr(tmp_path / "b.exr", {"beauty": b})
    assert main(["diff", str(pa), str(pb), "--crop", f"0,0,{W // 2},{H}"]) == 0
    assert _table(capsys.readouterr().out)["rmse"] == 0
    assert main(["diff", str(pa), str(pb), "--crop", f"{W // 2},0,{W // 2},{H}"]) == 0
    assert _table(capsys.readouterr().out)["rmse"] == pytest.approx(RMSE_SHIFT, rel=F32)
    assert main(["diff", str(pa), str(pb), "--crop", f"1,0,{W},{H}"]) == 2
    assert "inside" in capsys.readouterr().err
    assert main(["diff", str(pa), str(pb), "--crop", "1,2,3"]) == 2


def test_exposure_moves_the_delta_e_white_only(tmp_path, capsys):
    pa, pb = _pair(tmp_path)
    assert main(["diff", str(pa), str(pb)]) == 0
    base = _table(capsys.readouterr().out)
    assert main(["diff", str(pa), str(pb), "--exposure", "-2"]) == 0
    dark = _table(capsys.readouterr().out)
    assert dark["rmse"] == base["rmse"] and dark["flip_mean"] == base["flip_mean"]
    # another white: another L* of the pair (CIELAB is not scale invariant)
    assert dark["delta_e2000_mean"] != pytest.approx(base["delta_e2000_mean"], rel=1e-3)


def test_output_exr_top_level_rgb_is_the_chosen_map_and_error_png(tmp_path):
    from PIL import Image as PILImage

    pa, pb = _pair(tmp_path)
    err, png = tmp_path / "err.exr", tmp_path / "err.png"
    args = ["diff", str(pa), str(pb), "-o", str(err), "--error-png", str(png)]
    assert main([*args, "--error-map", "delta_e"]) == 0
    layers, attrs = read_exr(err)
    np.testing.assert_array_equal(layers["beauty"][..., 0], layers["delta_e"])
    assert attrs["localillum.diff.top_level"] == "delta_e"
    with PILImage.open(png) as im:  # the map enlarged to >= 360 px, a colour bar under it
        assert im.width >= 360 and im.height > im.width * H / W


def test_tail_metrics_are_one_list_with_auto(tmp_path, capsys):
    from localillum.validation.planner import TOLERANCE_METRICS

    pa, pb = _pair(tmp_path)
    # every metric --model auto accepts is a diff tolerance too
    for metric in TOLERANCE_METRICS:
        assert main(["diff", str(pa), str(pb), "--tolerance", f"{metric}=1e9"]) == 0, metric
    capsys.readouterr()


def test_diff_result_repr_is_short(tmp_path):
    import localillum as li

    pa, pb = _pair(tmp_path)
    r = li.diff(pa, pb)
    assert len(repr(r)) < 200 and "array" not in repr(r) and "delta_e2000_mean" in repr(r)
    json.dumps(r.to_dict(), allow_nan=False)
