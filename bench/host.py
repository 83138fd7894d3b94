"""The machine a benchmark ran on, in one line: the same code's figures
differ 2-3x between the hosts this project has run on (an AVX-512 EPYC runs
the thesis's convolutions in 37-49 ms a view, older ones took 62-97), so a
figure is only compared with one printed under the same line."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def host_line() -> str:
    model, flags = platform.processor() or "unknown CPU", set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
    except OSError:
        pass
    vector = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else "no AVX2"
    return f"host: {model}, {len(os.sched_getaffinity(0))} cores for this process, {vector}"
