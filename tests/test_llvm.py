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


def test_import_keeps_a_user_setting():
    env = dict(os.environ, DRJIT_LIBLLVM_PATH="/custom/libLLVM-18.so")
    code = "import os, localillum; print(os.environ['DRJIT_LIBLLVM_PATH'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "/custom/libLLVM-18.so"


def test_variant_errors_are_clear():
    with pytest.raises(BadInputError, match="not supported"):
        set_variant("llvm_ad_spectral_polarized")
    import drjit as dr

    if not dr.has_backend(dr.JitBackend.CUDA):
        with pytest.raises(BadInputError, match="no CUDA device"):
            set_variant("cuda_ad_rgb")
    assert set_variant("llvm_ad_rgb") == "llvm_ad_rgb"
