"""sb3_adr.machine: where numbers were computed, down to the kernels that round them."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from sb3_adr import machine

try:
    from numpy._core import _multiarray_umath as umath
except ImportError:  # numpy 1.x
    from numpy.core import _multiarray_umath as umath


def test_the_kernels_are_the_ones_numpy_and_torch_chose_here():
    kernels = machine.cpu_kernels()
    assert set(kernels) == {"numpy_simd", "blas", "torch_cpu", "libm"}
    # numpy's widest target that this CPU runs (a dispatch target it supports, else its baseline).
    supported = [name for name in umath.__cpu_dispatch__ if umath.__cpu_features__.get(name)]
    assert kernels["numpy_simd"] == (supported or list(umath.__cpu_baseline__))[-1]
    assert kernels["torch_cpu"] == torch.backends.cpu.get_cpu_capability()
    np.ones((4, 4)) @ np.ones(4)  # the BLAS is loaded with numpy; threadpoolctl comes with the bench extra
    assert isinstance(kernels["blas"], str) and kernels["blas"]


def test_without_threadpoolctl_the_blas_is_unknown_not_an_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "threadpoolctl", None)  # import fails
    assert machine.cpu_kernels()["blas"] is None


def test_the_description_names_the_cpu_and_its_kernels(monkeypatch):
    monkeypatch.setattr(machine, "cpu_model", lambda: "Some CPU")
    monkeypatch.setattr(machine, "cpu_kernels", lambda: {"numpy_simd": "X86_V4", "blas": None, "torch_cpu": "AVX512"})
    assert machine.describe_machine() == "Some CPU (numpy_simd X86_V4, torch_cpu AVX512)"
    monkeypatch.setattr(machine, "cpu_model", lambda: None)
    monkeypatch.setattr(machine, "cpu_kernels", lambda: {"numpy_simd": None, "blas": None, "torch_cpu": None})
    assert machine.describe_machine() == "an unknown CPU"


def test_the_c_library_and_fma_are_named_they_choose_the_physics_math():
    library, version = platform.libc_ver()
    libm = machine.cpu_kernels()["libm"]
    if not library:
        assert libm is None
        return
    assert libm.startswith(f"{library} {version}")
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        flags = next(line for line in cpuinfo.read_text().splitlines() if line.startswith("flags")).split()
        assert libm.endswith(", FMA" if "fma" in flags else ", no FMA")


def _kernels_in_a_new_process(settings):
    code = (
        "import json, numpy as np; np.ones((4, 4)) @ np.ones(4); "
        "from sb3_adr.machine import cpu_kernels; print(json.dumps(cpu_kernels()))"
    )
    env = {**os.environ, **settings}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(done.stdout)


def test_the_kernels_of_this_machine_need_no_setting():
    assert machine.kernel_settings(machine.cpu_kernels()) == ({}, [])
    assert machine.kernel_settings({}) == ({}, [])


def test_the_settings_make_a_new_process_choose_narrower_kernels():
    """numpy's baseline, OpenBLAS's Sandybridge core and torch's DEFAULT run on every x86-64 CPU that numpy's wheel
    runs on: asked for, a new process started with the settings reports them."""
    baseline = list(umath.__cpu_baseline__)[-1]
    wanted = {"numpy_simd": baseline, "blas": "openblas Sandybridge", "torch_cpu": "DEFAULT"}
    settings, unreachable = machine.kernel_settings(wanted)
    assert unreachable == []
    reported = _kernels_in_a_new_process(settings)
    assert {name: reported[name] for name in wanted} == wanted


def _settings_asked_by_a_process_with(pins, wanted):
    code = f"import json; from sb3_adr.machine import kernel_settings; print(json.dumps(kernel_settings({wanted!r})))"
    env = {**os.environ, **pins}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    settings, unreachable = json.loads(done.stdout)
    assert unreachable == []
    return settings


def test_a_process_started_with_pins_still_gets_the_whole_settings():
    """What the CPU runs is judged without the pins of the process that asks: its settings undo them (the widest
    kernels), and name every numpy target above the one wanted (numpy turns off only the targets it is told)."""
    capable = machine._capabilities()
    supported = capable["numpy_targets"]
    if not supported:
        pytest.skip("numpy dispatches to nothing above its baseline on this CPU: nothing to pin")
    pinned = {"NPY_DISABLE_CPU_FEATURES": " ".join(supported), "ATEN_CPU_CAPABILITY": "default"}
    widest = {"numpy_simd": supported[-1], "torch_cpu": capable["torch_cpu"]}
    settings = _settings_asked_by_a_process_with(pinned, widest)
    reported = _kernels_in_a_new_process({**pinned, **settings})
    assert {name: reported[name] for name in widest} == widest
    only_the_widest_off = {"NPY_DISABLE_CPU_FEATURES": supported[-1]}
    narrowest = {"numpy_simd": supported[0]}
    settings = _settings_asked_by_a_process_with(only_the_widest_off, narrowest)
    assert _kernels_in_a_new_process({**only_the_widest_off, **settings})["numpy_simd"] == supported[0]


def test_kernels_wider_than_this_cpu_and_another_c_library_are_said_to_be_out_of_reach(monkeypatch):
    capable = {"numpy_targets": ["X86_V3"], "numpy_baseline": ["X86_V2"], "torch_cpu": "AVX2"}
    monkeypatch.setattr(machine, "_unpinned_capabilities", lambda: capable)
    monkeypatch.setattr(machine, "cpu_kernels", lambda: {"numpy_simd": "X86_V3", "torch_cpu": "AVX2", "libm": "a"})
    wanted = {"numpy_simd": "X86_V4", "blas": "mkl", "torch_cpu": "AVX512", "libm": "glibc 1.0, no FMA"}
    assert machine.kernel_settings(wanted) == ({}, ["numpy_simd", "blas", "torch_cpu", "libm"])
    # OpenBLAS runs a forced core whatever the CPU: a core whose instructions this CPU lacks, or one it does not
    # know, is out of reach
    monkeypatch.setattr(machine, "_cpuinfo", lambda field: "fpu sse3 ssse3 sse4_1 sse4_2 avx avx2 fma")
    assert machine.kernel_settings({"blas": "openblas SkylakeX"}) == ({}, ["blas"])
    assert machine.kernel_settings({"blas": "openblas SomeFutureCore"}) == ({}, ["blas"])
    assert machine.kernel_settings({"blas": "openblas Zen"}) == ({"OPENBLAS_CORETYPE": "Zen"}, [])
