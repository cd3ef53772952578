"""Weights on disk: safetensors beside a JSON config, never pickle.

Shipped weights are float16 (`save_weights`); training checkpoints keep float32 and the
optimizer's moments (`save_checkpoint`), all as named tensors plus JSON metadata.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save


def beside(path: Path, suffix: str) -> Path:
    """`path`.safetensors or `path`.json: `path` names the pair without a suffix, and may hold
    dots (`runs/avg.v2`); a path given with either suffix names the same pair."""
    path = Path(path)
    if path.suffix in (".safetensors", ".json"):
        path = path.with_suffix("")
    return path.with_name(path.name + suffix)


def _atomic(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def save_weights(tensors: dict[str, torch.Tensor], config: dict, path: Path, half: bool = True) -> None:
    """`path`.safetensors (float16 unless `half` is false) and `path`.json with the config."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = {k: (v.detach().half() if half and v.is_floating_point() else v.detach()).contiguous().cpu() for k, v in tensors.items()}
    # the bytes written here, not by safetensors' save_file: its files are mode 0600 whatever
    # the umask, so shipped weights would be unreadable to other users (a server's, say)
    _atomic(beside(path, ".safetensors"), lambda p: p.write_bytes(save(out)))
    _atomic(beside(path, ".json"), lambda p: p.write_text(json.dumps(config, indent=1)))


def load_weights(path: Path) -> tuple[dict[str, torch.Tensor], dict]:
    """(tensors as float32, config) from `path`.safetensors and `path`.json."""
    return read_tensors(beside(path, ".safetensors")), _config(beside(path, ".json"))


def read_tensors(weights: Path) -> dict[str, torch.Tensor]:
    """The tensors of a .safetensors file, floating ones as float32."""
    if not weights.exists():
        raise FileNotFoundError(f"no weights at {weights}")
    return {k: v.float() if v.is_floating_point() else v for k, v in _read(weights).items()}


def _read(weights: Path) -> dict[str, torch.Tensor]:
    try:
        return load_file(str(weights))
    except SafetensorError as exc:
        raise ValueError(f"{weights} is not a readable safetensors file ({exc})") from None


def _config(path: Path) -> dict:
    if not path.is_file():
        raise FileNotFoundError(f"no config {path} beside the weights")
    try:
        return json.loads(path.read_text())
    except ValueError as exc:
        raise ValueError(f"{path} is not JSON ({exc})") from None


def average_weights(paths: list[Path]) -> tuple[dict[str, torch.Tensor], dict]:
    """The mean, tensor by tensor, of networks with the same tensors (the ends of one training
    chain, say): one network of the same config, so no cost at inference. The config is the
    first network's, with the sources listed under "averaged"."""
    if len(paths) < 2:
        raise ValueError("averaging needs at least two networks")
    loaded = [load_weights(p) for p in paths]
    first, meta = loaded[0]
    for path, (tensors, _) in zip(paths[1:], loaded[1:]):
        if {k: v.shape for k, v in tensors.items()} != {k: v.shape for k, v in first.items()}:
            raise ValueError(f"{path} does not have the tensors of {paths[0]}: only networks of one config can be averaged")
    mean = {k: torch.stack([t[k] for t, _ in loaded]).mean(0) if v.is_floating_point() else v for k, v in first.items()}
    return mean, {**meta, "averaged": [str(p) for p in paths]}


def optimizer_tensors(optimizer: torch.optim.Optimizer, prefix: str) -> dict[str, torch.Tensor]:
    """The optimizer's per-parameter state as named tensors (step counts included)."""
    out = {}
    params = [p for g in optimizer.param_groups for p in g["params"]]
    for i, p in enumerate(params):
        for key, value in optimizer.state.get(p, {}).items():
            out[f"{prefix}.{i}.{key}"] = value if torch.is_tensor(value) else torch.tensor(value)
    return out


def load_optimizer_tensors(optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], prefix: str) -> None:
    params = [p for g in optimizer.param_groups for p in g["params"]]
    for name, value in tensors.items():
        if not name.startswith(prefix + "."):
            continue
        i, key = name[len(prefix) + 1:].split(".", 1)
        optimizer.state[params[int(i)]][key] = value.clone()


def save_checkpoint(path: Path, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    save_weights(tensors, meta, path, half=False)


def load_checkpoint(path: Path) -> tuple[dict[str, torch.Tensor], dict] | None:
    path = Path(path)
    if not beside(path, ".safetensors").exists():
        return None
    return _read(beside(path, ".safetensors")), _config(beside(path, ".json"))
