"""Freed heap memory kept in the process (``cpu_memory.keep_freed_memory``): a repeated large allocation
stops faulting its pages in, and the policy sets it on CPU unless told not to."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from genh2r_plugin.policies.genh2r import cpu_memory, modeling_genh2r
from genh2r_plugin.policies.genh2r.configuration_genh2r import handover_config

# A 64 MiB tensor allocated, written and freed three times: the pages faulted in per round, before and
# after keep_freed_memory(), in a fresh interpreter (the setting is process-wide, and this one has it).
PROBE = textwrap.dedent(
    """
    import resource, torch
    from genh2r_plugin.policies.genh2r.cpu_memory import keep_freed_memory

    def faults_per_round():
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        for _ in range(3):
            torch.ones(16 << 20).add_(1)
        return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 3

    torch.ones(16 << 20)
    default = faults_per_round()
    kept = keep_freed_memory()
    faults_per_round()  # the heap grows to the tensor's size once
    print(default, kept, faults_per_round())
    """
)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_freed_memory_is_reused_without_page_faults():
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True)
    default, kept, after = out.stdout.split()
    assert kept == "True"
    assert float(default) > 10_000, "glibc should map a 64 MiB tensor afresh (16k pages) each time"
    assert float(after) < float(default) / 20


def test_the_policy_keeps_freed_memory_on_cpu_unless_told_not_to(monkeypatch):
    calls = []
    monkeypatch.setattr(modeling_genh2r, "keep_freed_memory", lambda: calls.append(1) or True)
    modeling_genh2r.GenH2RPolicy(handover_config(num_points=256, keep_freed_memory=False))
    assert calls == []
    modeling_genh2r.GenH2RPolicy(handover_config(num_points=256))
    assert calls == [1]


def test_keep_freed_memory_is_idempotent():
    first = cpu_memory.keep_freed_memory()
    assert cpu_memory.keep_freed_memory() == first
