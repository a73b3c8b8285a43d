"""Tests of libLLVM discovery (localillum._llvm) and variant selection."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from localillum import _llvm
from localillum.errors import BadInputError, LLVMNotFoundError
from localillum.variant import set_variant


@pytest.mark.parametrize(
    "name,major",
    [
        ("libLLVM-19.so", 19),  # Debian libllvm19
        ("libLLVM-14.0.6.so.1", 14),  # Debian 12 default
        ("libLLVM.so.19.1", 19),  # soname form
        ("libLLVM-17git.so", 17),  # development build
        ("libfoo.so", None),  # not LLVM
    ],
)
def test_llvm_major(name, major):
    assert _llvm.llvm_major(f"/usr/lib/x86_64-linux-gnu/{name}") == major


def _fake(tmp_path, *names):
    for n in names:
        (tmp_path / n).write_bytes(b"\x7fELF")
    return (str(tmp_path),)


def test_newest_usable_llvm_is_chosen(tmp_path):
    dirs = _fake(tmp_path, "libLLVM-14.so", "libLLVM-15.so.1", "libLLVM-17.so", "libLLVM-19.so")
    assert _llvm.find_libllvm(dirs).endswith("libLLVM-19.so")


def test_only_old_llvm_gives_one_line_error_naming_the_fix(tmp_path):
    dirs = _fake(tmp_path, "libLLVM-14.so", "libLLVM-15.so")
    with pytest.raises(LLVMNotFoundError) as e:
        _llvm.find_libllvm(dirs)
    msg = str(e.value)
    assert "LLVM 14" in msg and "LLVM 15" in msg and "apt-get install libllvm19" in msg
    assert "DRJIT_LIBLLVM_PATH" in msg and "\n" not in msg


def test_no_llvm_at_all(tmp_path):
    with pytest.raises(LLVMNotFoundError, match="no libLLVM found"):
        _llvm.find_libllvm((str(tmp_path),))


def test_import_sets_the_variable_when_unset():
    env = {k: v for k, v in os.environ.items() if k != "DRJIT_LIBLLVM_PATH"}
    code = "import os, localillum; print(os.environ['DRJIT_LIBLLVM_PATH'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    path = out.stdout.strip()
    assert os.path.isfile(path) and _llvm.llvm_major(path) >= _llvm.MIN_LLVM_MAJOR


def _good_libllvm() -> str:
    try:
        return _llvm.find_libllvm()
    except LLVMNotFoundError:
        pytest.skip("no libLLVM >= 16 on this machine")


def _in_fresh_process(code: str, **env) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if k != "DRJIT_LIBLLVM_PATH"}
    full.update(env)
    return subprocess.run(
        [sys.executable, "-c", code], env=full, capture_output=True, text=True, timeout=120
    )


def test_import_keeps_a_working_user_setting(tmp_path):
    # a libLLVM >= 16 under a name of the user's choosing (its version from the link target)
    link = tmp_path / "my-llvm.so"
    link.symlink_to(_good_libllvm())
    code = "import os, localillum; print(os.environ['DRJIT_LIBLLVM_PATH'])"
    out = _in_fresh_process(code, DRJIT_LIBLLVM_PATH=str(link))
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(link)


def _old_libllvm() -> str:
    for name in ("libLLVM-15.so", "libLLVM-15.so.1", "libLLVM-14.so", "libLLVM-14.so.1"):
        for d in _llvm.SEARCH_DIRS:
            path = os.path.join(d, name)
            if os.path.isfile(path):
                return path
    pytest.skip("no LLVM 14 / 15 installed to try")


@pytest.mark.parametrize("kind", ["llvm15", "missing", "not-a-library"])
def test_a_user_setting_that_cannot_work_is_one_line_naming_the_fix(tmp_path, kind):
    """Found: DRJIT_LIBLLVM_PATH set to LLVM 15 aborted in the JIT with 43
    lines of LLVM output and exit 134. Now: exit 2, one line naming the
    setting, its version and the fix (unset it: the working libLLVM found)."""
    good = _good_libllvm()
    if kind == "llvm15":
        bad, words = _old_libllvm(), ["which crashes Dr.Jit's JIT", "LLVM 1"]
    elif kind == "missing":
        bad, words = str(tmp_path / "libLLVM-19.so"), ["does not exist"]
    else:
        (tmp_path / "notllvm.so").write_text("hello")
        bad, words = str(tmp_path / "notllvm.so"), ["is not a libLLVM"]
    (tmp_path / "out").mkdir()
    out = tmp_path / "out" / "x.exr"
    code = (
        "import sys; from localillum.commands import main; "
        f"sys.exit(main(['render', 'builtin:spheres', '-o', {str(out)!r}, "
        "'--resolution', '8x6']))"
    )
    res = _in_fresh_process(code, DRJIT_LIBLLVM_PATH=bad)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, res.stderr
    assert len(lines) == 1, res.stderr
    assert f"DRJIT_LIBLLVM_PATH={bad}" in lines[0] and "unset DRJIT_LIBLLVM_PATH" in lines[0]
    assert good in lines[0]
    assert all(w in lines[0] for w in words), lines[0]
    assert not out.exists()


def test_library_major_asks_the_library_when_the_name_says_nothing(tmp_path):
    good = _good_libllvm()
    link = tmp_path / "libLLVM.so"  # no version in the name, nor in the folder
    try:
        os.link(os.path.realpath(good), link)  # a hard link: realpath keeps this name
    except OSError:
        pytest.skip("cannot hard-link the libLLVM into the temporary folder")
    assert _llvm.llvm_major(link) is None
    assert _llvm.library_major(link) == _llvm.llvm_major(good)


def test_no_usable_llvm_is_reported_by_set_variant_not_at_import():
    """No libLLVM >= 16 anywhere: importing works (``scenes``, ``--help``, the
    CUDA variants need none) and choosing an llvm variant is one line."""
    code = (
        "import os, localillum._llvm as L\n"
        "from localillum.errors import LLVMNotFoundError\n"
        "from localillum.variant import set_variant\n"
        "os.environ.pop('DRJIT_LIBLLVM_PATH')\n"
        "L.find_libllvm.__defaults__ = ((),)\n"
        "print(L.configure_libllvm())\n"
        "try:\n"
        "    set_variant('llvm_ad_rgb')\n"
        "except LLVMNotFoundError as e:\n"
        "    print(e)\n"
    )
    out = _in_fresh_process(code)
    assert out.returncode == 0, out.stderr
    path, problem = out.stdout.strip().splitlines()
    assert path == "None"
    assert "needs LLVM: no libLLVM found" in problem and "apt-get install libllvm19" in problem


def test_variant_errors_are_clear():
    with pytest.raises(BadInputError, match="not supported"):
        set_variant("llvm_ad_spectral_polarized")
    # Found: --variant scalar_rgb was offered and ended in a TypeError (exit 1);
    # localillum's kernels are vectorized: only the plugins register there
    with pytest.raises(
        BadInputError, match="not supported; choose one of llvm_ad_rgb, cuda_ad_rgb"
    ):
        set_variant("scalar_rgb")
    import drjit as dr

    if not dr.has_backend(dr.JitBackend.CUDA):
        with pytest.raises(BadInputError, match="no CUDA device"):
            set_variant("cuda_ad_rgb")
    assert set_variant("llvm_ad_rgb") == "llvm_ad_rgb"
