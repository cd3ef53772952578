"""What the machine's arithmetic is good at, and running a training step accordingly."""
from __future__ import annotations

import contextlib
import functools
from pathlib import Path

import torch


@functools.cache
def bfloat16_is_fast() -> bool:
    """True on CPUs with native bfloat16 matrix units (AMX or AVX-512 BF16); read once (every
    training step asks it twice)."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def bfloat16_step(device: torch.device, wanted: bool) -> contextlib.AbstractContextManager:
    """The forward pass of a training step in bfloat16 autocast (float32 weights, optimizer and
    losses), where `wanted` and the device has fast bfloat16: a CUDA GPU, or a CPU with AMX or
    AVX-512 BF16. On such a CPU (2 threads) a step of the shipped sketch network's training
    went from 0.77 to 0.50 s (its forward and backward 365 -> 200 ms a batch of 32, the
    decoder's occupancy term 140 -> 95 ms; the rest is reading and augmenting the sketches).
    There attention takes the plain matrix-product path: the fused kernel's backward took
    13 ms a layer on 64 tokens, 14 times its forward."""
    if not wanted or not (device.type == "cuda" or bfloat16_is_fast()):
        return contextlib.nullcontext()
    stack = contextlib.ExitStack()
    stack.enter_context(torch.autocast(device.type, dtype=torch.bfloat16))
    if device.type == "cpu":
        from torch.nn.attention import SDPBackend, sdpa_kernel

        stack.enter_context(sdpa_kernel(SDPBackend.MATH))
    return stack
