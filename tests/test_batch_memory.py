"""A batch process keeps the memory its jobs free for the next job
(:func:`localillum.batch.jobs.retain_freed_memory`): fewer fresh pages, each
faulted and zeroed, per job."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from localillum.batch.jobs import retain_freed_memory

#: a batch's pattern: the main thread allocates a 1024x768 job's layers, two
#: writer threads encode them (ZIP, in memory as the batch does) and free them
PATTERN = textwrap.dedent(
    """
    import resource, sys, tempfile, os
    from concurrent.futures import ThreadPoolExecutor
    import numpy as np
    if sys.argv[1] == "on":
        from localillum.batch.jobs import retain_freed_memory
        assert retain_freed_memory()
    from localillum.outputs.exr import write_exr

    folder = tempfile.mkdtemp()
    base = np.random.default_rng(0).random((3, 768, 1024), dtype=np.float32)
    pool = ThreadPoolExecutor(2)

    def write(k, img, a):
        write_exr(os.path.join(folder, f"{k % 3}.exr"), {"beauty": img, "A": a}, {})

    futures, start = [], None
    for k in range(16):
        if k == 4:  # after the warm-up
            start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        img = np.empty((3, 768, 1024), np.float32)
        img[:] = base
        alpha = np.ones((768, 1024), np.float32)
        futures.append(pool.submit(write, k, img.transpose(1, 2, 0), alpha))
        del img
        while len(futures) > 2:
            futures.pop(0).result()
    for f in futures:
        f.result()
    print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start) / 12)
    """
)


def _faults_per_job(mode: str) -> float:
    out = subprocess.run(
        [sys.executable, "-c", PATTERN, mode], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    return float(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_retained_memory_cuts_the_page_faults_of_a_batchs_allocations():
    """Measured: 460-650 page faults a job with glibc's defaults, 70-80 with
    the batch's settings; the test asks for under 40 % of the default."""
    default, retained = _faults_per_job("off"), _faults_per_job("on")
    assert retained < 0.4 * default, (retained, default)


def test_retain_freed_memory_is_idempotent():
    assert retain_freed_memory() == retain_freed_memory()
