"""Image regression tests in your own pytest, with localillum's metrics.

Installed with localillum (entry point ``pytest11``), as pytest-mpl and
pytest-regressions are: a test asks for the ``localillum_image_regression``
fixture and checks an image against a stored baseline EXR::

    import localillum as li

    def test_my_scene(localillum_image_regression):
        img = li.render(li.load("scene.xml"), shading="phong", resolution="64x48")
        localillum_image_regression.check(img)          # baselines/<module>/test_my_scene.exr

``check`` compares with :func:`localillum.diff` (the image plays A, the
baseline the reference) against tolerances (default
:data:`DEFAULT_TOLERANCES`; any metric of
:data:`localillum.validation.metrics.ALL_METRICS`). When one is exceeded the
test fails naming the metrics and a folder holding ``actual.exr``,
``baseline.exr``, ``error.exr`` (error maps, ꟻLIP in the top-level R, G, B),
``error_flip.png`` / ``error_delta_e.png`` (false colour with a colour bar)
and ``actual.png`` / ``baseline.png`` previews.

Options:

- ``--localillum-update``: write (or overwrite) the baselines instead of
  comparing (as pytest-mpl's ``--mpl-generate-path``); the tests pass.
- ``--localillum-baselines DIR``: the baseline folder [``baselines`` beside
  each test file].
- ``--localillum-results DIR``: where failures write their images
  [``localillum-results`` under pytest's rootdir].

A missing baseline fails the test (run once with ``--localillum-update`` and
commit the EXRs).
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest

__all__ = ["DEFAULT_TOLERANCES", "ImageRegression", "localillum_image_regression"]

#: a regression of a deterministic render: well under one just-noticeable
#: difference on average, and no 2×2 block visibly different
DEFAULT_TOLERANCES: Mapping[str, float] = {
    "delta_e2000_mean": 0.1,
    "delta_e2000_worst_feature": 2.0,
}


def pytest_addoption(parser) -> None:
    group = parser.getgroup("localillum", "localillum image regression")
    group.addoption(
        "--localillum-update",
        action="store_true",
        default=False,
        help="write the localillum_image_regression baselines instead of comparing",
    )
    group.addoption(
        "--localillum-baselines",
        metavar="DIR",
        default=None,
        help="folder of the baseline EXRs [baselines/ beside each test file]",
    )
    group.addoption(
        "--localillum-results",
        metavar="DIR",
        default=None,
        help="folder for the actual, baseline and error images of failures "
        "[localillum-results/ under the rootdir]",
    )


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "image"


class ImageRegression:
    """What the ``localillum_image_regression`` fixture gives a test."""

    def __init__(self, request) -> None:
        self._request = request
        config = request.config
        self.update: bool = bool(config.getoption("--localillum-update"))
        test_file = Path(str(request.node.path))
        base = config.getoption("--localillum-baselines")
        self.baseline_dir = (
            Path(base) if base else test_file.parent / "baselines"
        ) / test_file.stem
        results = config.getoption("--localillum-results")
        self.results_dir = (
            Path(results) if results else Path(str(config.rootpath)) / "localillum-results"
        ) / _safe(request.node.nodeid)
        self._count = 0

    def baseline_path(self, name: str | None = None) -> Path:
        """The EXR a ``check(..., name=name)`` compares with."""
        return self.baseline_dir / f"{_safe(name or self._request.node.name)}.exr"

    def check(
        self,
        image: Any,
        name: str | None = None,
        *,
        tolerances: Mapping[str, float] | None = None,
        layer: str = "beauty",
    ):
        """Compare ``image`` with its baseline; fail the test beyond a tolerance.

        ``image``: a :class:`localillum.Image`, an (H, W, 3) array of linear
        radiance, an image file (EXR, PNG, HDR) or a callable returning one
        of these (e.g. ``lambda: li.render(scene)``). ``name``: the baseline's
        name [the test's name; give one per check when a test checks several].
        Returns the :class:`localillum.DiffResult` (None when updating).
        """
        import localillum as li

        from .outputs.exr import write_exr

        if callable(image) and not isinstance(image, (np.ndarray, li.Image)):
            image = image()
        self._count += 1
        baseline = self.baseline_path(name)
        if self.update:
            baseline.parent.mkdir(parents=True, exist_ok=True)
            _write_image(image, baseline, write_exr)
            return None
        if not baseline.is_file():
            pytest.fail(
                f"localillum image regression: no baseline {baseline}; run pytest with "
                "--localillum-update to create it (and commit it)",
                pytrace=False,
            )
        tol = dict(DEFAULT_TOLERANCES if tolerances is None else tolerances)
        result = li.diff(image, baseline, layer=layer, tolerances=tol)
        if result.passed:
            return result
        folder = self.results_dir / (_safe(name) if name else f"check{self._count}")
        self._write_failure(folder, image, baseline, result, write_exr)
        bad = ", ".join(
            f"{m} {v:.4g} {'<' if m == 'ztest_pass_fraction' else '>'} {b:g}"
            for m, (v, b, ok) in result.checks.items()
            if not ok
        )
        pytest.fail(
            f"localillum image regression: {baseline.name} differs: {bad} "
            f"(bias: mean A / mean B = {_ratio(result)}); images in {folder} "
            "(actual.exr, baseline.exr, error.exr, error_*.png); if the change is intended, "
            "rerun with --localillum-update",
            pytrace=False,
        )

    def _write_failure(self, folder: Path, image, baseline: Path, result, write_exr) -> None:
        from .outputs.png import error_png_with_bar, write_png_preview

        if folder.exists():
            shutil.rmtree(folder)  # ours: the previous run of this test
        folder.mkdir(parents=True)
        _write_image(image, folder / "actual.exr", write_exr)
        shutil.copyfile(baseline, folder / "baseline.exr")
        maps = result.maps
        top = "flip" if "flip" in maps else "abs_diff"
        rgb = maps[top] if maps[top].ndim == 3 else np.repeat(maps[top][..., None], 3, axis=-1)
        write_exr(folder / "error.exr", {"beauty": rgb, **maps})
        for kind in ("flip", "delta_e"):
            if kind in maps:
                error_png_with_bar(folder / f"error_{kind}.png", maps[kind], kind)
        from .outputs.exr import read_exr

        for stem, path in (("actual", folder / "actual.exr"), ("baseline", baseline)):
            layers, _ = read_exr(path)
            write_png_preview(folder / f"{stem}.png", layers["beauty"])


def _write_image(image, path: Path, write_exr: Callable) -> None:
    import localillum as li

    if isinstance(image, li.Image):
        image.save(path)
    elif isinstance(image, np.ndarray):
        write_exr(path, {"beauty": np.asarray(image, np.float32)})
    else:
        src = Path(image)
        if src.suffix.lower() == ".exr":
            shutil.copyfile(src, path)
        else:
            from .api import read_linear_rgb

            write_exr(path, {"beauty": read_linear_rgb(src)})


@pytest.fixture
def localillum_image_regression(request) -> ImageRegression:
    """Compare images with stored baseline EXRs (module docs)."""
    return ImageRegression(request)


def _ratio(result) -> str:
    r = result.stats.get("mean_ratio")
    return "–" if r is None else f"{r:.4g}"
