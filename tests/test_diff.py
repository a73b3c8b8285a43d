"""``localillum diff A.exr B.exr``: metrics table, error maps, tolerances, exit codes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from localillum.commands import main
from localillum.outputs.exr import read_exr, write_exr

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


def _table(out: str) -> dict[str, float]:
    rows = {}
    for line in out.splitlines()[2:]:
        name, value, *_ = line.split()
        rows[name] = float(value)
    return rows


def test_identical_images_are_zero_and_exit_0(tmp_path, capsys):
    pa, _ = _pair(tmp_path)
    assert (
        main(["diff", str(pa), str(pa), "--tolerance", "rmse=0", "--tolerance", "flip_mean=0"]) == 0
    )
    rows = _table(capsys.readouterr().out)
    assert set(rows) == {
        "rmse",
        "relmse",
        "smape",
        "delta_e2000_mean",
        "delta_e2000_p95",
        "flip_mean",
    }
    assert all(v == 0 for v in rows.values()), rows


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
    assert set(rows) == {"rmse", "relmse", "smape"} and rows["rmse"] == 0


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
    same = capsys.readouterr().out
    assert all(v == 0 for v in _table(same).values())
    tight = ["--tolerance", "delta_e2000_mean=0.5"]
    assert main(["diff", str(d / "flat.exr"), str(d / "phong.exr"), *tight]) == 1
    rows = _table(capsys.readouterr().out)
    assert rows["delta_e2000_mean"] > 0.5 and rows["rmse"] > 0
