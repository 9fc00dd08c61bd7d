"""Native CPU kernels for dense layers (``dense_kernels.cc``) and Gumbel noise
(``noise_kernels.cc``) through XLA's FFI.

XLA:CPU forms a layer's product at about half of what this machine's cores can do at these
shapes, and then makes separate passes over memory for the bias, the ReLU and its mask
(README, Performance). The kernels here do the product with those steps fused into it: a
layer of 64 or more rows in one call per pass (``forward``, ``backward``; a layer narrower than
16 outputs vectorised over its inputs instead), and a whole MLP in one call per pass
(``chain_forward``, ``chain_backward``), each thread taking a chunk of rows through every layer
so that the activations stay in cache between layers (the few rows of an environment frame run
on the calling thread), and a critic's regression on its targets, loss and gradients, in one
pass (``chain_regression``). A chain's input may come in parts side by side (``parts``), which
the kernels read where they lie: a critic's input of every agent's observation and action is
never concatenated; ``gumbel`` draws ``riskmarl.prng.gumbel``'s noise on both cores.
They are compiled with the system's C++ compiler the first time a process needs them and
cached (``$RISKMARL_CACHE_DIR``, default ``~/.cache/riskmarl``), and used for float32 on the
CPU backend of an x86-64 machine with AVX-512. Everywhere else, or with
``RISKMARL_NATIVE_KERNELS=0``, or if the compiler is missing, ``riskmarl.networks`` and
``riskmarl.prng`` use plain XLA; the two agree to float32 rounding (tests/test_networks.py,
tests/test_prng.py).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import math
import os
import platform
import subprocess
import tempfile
import warnings
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

SOURCES = tuple(Path(__file__).with_name(f) for f in ("dense_kernels.cc", "noise_kernels.cc", "parallel.h"))
SWITCH = "RISKMARL_NATIVE_KERNELS"
MIN_ROWS = 64
MAX_LAYERS = 8  # of a chain in one call (dense_kernels.cc: kMaxLayers)
MAX_PARTS = 8  # of a chain's input (dense_kernels.cc: kMaxParts)

Parts = Sequence[tuple[jax.Array, int, int]]  # an input side by side in parts: (array, start, stop) of its columns
TARGETS = tuple(f"riskmarl_dense_backward{relu}{part}" for relu in ("", "_relu") for part in ("", "_params", "_input")) + tuple(
    f"riskmarl_chain_{what}{relu}" for what in ("forward", "backward") for relu in ("", "_relu")) + (
    "riskmarl_chain_regression", "riskmarl_gumbel")


def cache_dir() -> Path:
    """Where the compiled library is kept."""
    if os.environ.get("RISKMARL_CACHE_DIR"):
        return Path(os.environ["RISKMARL_CACHE_DIR"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "riskmarl"


def _compile() -> Path:
    """The library for this source, jaxlib and compiler, built if not cached (atomically, so
    processes building at once do not see each other's half-written file)."""
    import jaxlib

    cxx = os.environ.get("CXX", "c++")
    source = b"".join(f.read_bytes() for f in SOURCES)
    tag = hashlib.sha256(source + f"{jaxlib.__version__} {cxx}".encode()).hexdigest()[:16]
    out = cache_dir() / f"kernels-{tag}.so"
    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, suffix=".so.tmp")
    os.close(fd)
    try:
        subprocess.run([cxx, "-O3", "-std=c++17", "-shared", "-fPIC", "-w", "-I", jax.ffi.include_dir(),
                        *(str(f) for f in SOURCES if f.suffix == ".cc"),
                        "-o", tmp], check=True, capture_output=True, text=True)
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


_registered = None  # the library whose kernels XLA calls


@functools.cache
def available() -> bool:
    """Whether the kernels can run here (compiling them on the first call)."""
    if os.environ.get(SWITCH, "1") == "0" or platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        lib = ctypes.CDLL(str(_compile()))
    except (OSError, subprocess.CalledProcessError, AttributeError) as e:  # AttributeError: a jax without jax.ffi
        detail = getattr(e, "stderr", None) or str(e)
        warnings.warn(f"riskmarl: native CPU kernels not built, using XLA's products ({detail.strip()[:300]})",
                      stacklevel=2)
        return False
    if not lib.riskmarl_dense_supported():
        return False
    global _registered
    if _registered is None:  # XLA takes a target name once per process
        for name in TARGETS:
            jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(lib, name)), platform="cpu")
        _registered = lib
    return True


def _native(dtypes) -> bool:
    """The kernels' common condition: float32 throughout, the CPU backend, the kernels available."""
    return jax.default_backend() == "cpu" and all(jnp.dtype(d) == jnp.float32 for d in dtypes) and available()


def applies(x: jax.Array, w: jax.Array, b: jax.Array) -> bool:
    """Whether ``dense(x, w, b)`` runs on the kernels: float32 on the CPU backend, one layer's
    weight (K, N) and bias (N,) (vmap adds the batch axes), at least 64 rows, and the kernels
    available. Fewer rows stay with XLA, whose call costs less than waking a thread (the frame
    loop's, one per seed, go through ``chain_forward``)."""
    return (w.ndim == 2 and b.ndim == 1 and x.ndim >= 1 and math.prod(x.shape[:-1]) >= MIN_ROWS
            and x.shape[-1] == w.shape[0] and b.shape[0] == w.shape[1] and _native((x.dtype, w.dtype, b.dtype)))


def parts(x) -> list[tuple[jax.Array, int, int]]:
    """An input as the chain kernels take it, (array, start, stop) windows side by side: ``x``
    an array (one part), or a sequence of arrays and windows."""
    if hasattr(x, "shape"):
        return [(x, 0, x.shape[-1])]
    return [p if isinstance(p, tuple) else (p, 0, p.shape[-1]) for p in x]


def chain_applies(parts: Parts, layers: list[dict]) -> bool:
    """Whether ``chain_forward`` and ``chain_backward`` take these layers (one MLP's, (K, N)
    weights and (N,) biases; vmap adds the batch axes) on an input in these parts: 1 to
    MAX_PARTS windows of arrays with the same rows, their widths summing to K, 1 to MAX_LAYERS
    layers whose shapes chain, float32 on the CPU backend, and the kernels available. Any number
    of rows: fewer than 64 in all run on the calling thread."""
    if not 1 <= len(parts) <= MAX_PARTS or not 1 <= len(layers) <= MAX_LAYERS:
        return False
    rows = parts[0][0].shape[:-1]
    if any(x.ndim == 0 or x.shape[:-1] != rows or not 0 <= start < stop <= x.shape[-1] for x, start, stop in parts):
        return False
    widths = [sum(stop - start for _, start, stop in parts)] + [layer["w"].shape[-1] for layer in layers]
    return (all(layer["w"].shape == (k, n) and layer["b"].shape == (n,) for layer, k, n in zip(layers, widths, widths[1:]))
            and _native([x.dtype for x, _, _ in parts] + [p.dtype for layer in layers for p in (layer["w"], layer["b"])]))


def chain_forward(parts: Parts, layers: list[dict], relu_first: bool, keep: bool, add: jax.Array | None = None):
    """``y = L_n(...L_1(x))``, ``L_l(h) = act_l(h) @ w_l + b_l``, act_l the ReLU for l > 1 and
    for l = 1 if ``relu_first``, plus ``add`` (of L_1's output shape) on L_1's output if given,
    x the concatenation of the ``parts`` (not formed: each is read where it lies):
    (y, [h_1, ..., h_{n-1}]), the hidden pre-activations ``chain_backward`` takes if ``keep``,
    else (y, None)."""
    rows = parts[0][0].shape[:-1]
    widths = [layer["w"].shape[1] for layer in layers]
    outs = [jax.ShapeDtypeStruct(rows + (n,), parts[0][0].dtype) for n in ([widths[-1]] + (widths[:-1] if keep else []))]
    name = "riskmarl_chain_forward" + ("_relu" if relu_first else "")
    y, *hidden = jax.ffi.ffi_call(name, outs, vmap_method="expand_dims")(
        *_inputs(parts), *_params(layers), *([] if add is None else [add]), windows=_windows(parts))
    return y, (hidden if keep else None)


def chain_backward(parts: Parts, weights: list, hidden: list, g: jax.Array, relu_first: bool, dx_part: int | None,
                   need_params: bool):
    """Gradients of ``chain_forward`` for the output gradient ``g``, from its kept ``hidden``:
    (the gradient of part ``dx_part``, a whole array, or None; [(dw_l, db_l) for every layer]
    or None)."""
    if dx_part is not None:
        x, start, stop = parts[dx_part]
        assert (start, stop) == (0, x.shape[-1]), "the kernels form the gradient of a whole part"
    outs = ([jax.ShapeDtypeStruct(parts[dx_part][0].shape, g.dtype)] if dx_part is not None else []) + (
        _gradient_shapes(weights) if need_params else [])
    name = "riskmarl_chain_backward" + ("_relu" if relu_first else "")
    res = jax.ffi.ffi_call(name, outs, vmap_method="expand_dims")(
        *_inputs(parts), *weights, *hidden, g, windows=_windows(parts), dx_part=np.int64(-1 if dx_part is None else dx_part))
    dx = res[0] if dx_part is not None else None
    grads = res[int(dx_part is not None):]
    return dx, (list(zip(grads[::2], grads[1::2])) if need_params else None)


def regression_applies(parts: Parts, layers: list[dict], y: jax.Array) -> bool:
    """Whether ``chain_regression`` takes this MLP and these targets: the conditions of
    ``chain_applies``, one output, and float32 targets of the input's rows."""
    return (chain_applies(parts, layers) and layers[-1]["w"].shape[-1] == 1 and y.shape == parts[0][0].shape[:-1]
            and _native((y.dtype,)))


def chain_regression(parts: Parts, layers: list[dict], y: jax.Array):
    """The regression of a one-output MLP on targets ``y`` (the input's rows): its loss
    ``mean((mlp(x)[..., 0] - y) ** 2)`` and the loss's gradient, [(dw_l, db_l)], in one pass."""
    outs = [jax.ShapeDtypeStruct((), y.dtype)] + _gradient_shapes([layer["w"] for layer in layers])
    loss, *grads = jax.ffi.ffi_call("riskmarl_chain_regression", outs, vmap_method="expand_dims")(
        *_inputs(parts), *_params(layers), y, windows=_windows(parts))
    return loss, list(zip(grads[::2], grads[1::2]))


def _inputs(parts: Parts) -> list:
    """The parts' arrays, the chain kernels' first operands."""
    return [x for x, _, _ in parts]


def _windows(parts: Parts) -> np.ndarray:
    """Each part's first column and width, as the chain kernels take them."""
    return np.array([v for _, start, stop in parts for v in (start, stop - start)], np.int64)


def _params(layers: list[dict]) -> list:
    """w_1, b_1, ..., w_n, b_n: the layers' operands as the chain kernels take them."""
    return [p for layer in layers for p in (layer["w"], layer["b"])]


def _gradient_shapes(weights: list) -> list:
    """dw_l, db_l of every layer, as the chain kernels return them."""
    return [s for w in weights for s in (jax.ShapeDtypeStruct(w.shape, w.dtype), jax.ShapeDtypeStruct(w.shape[1:], w.dtype))]


def forward(x: jax.Array, w: jax.Array, b: jax.Array, relu_in: bool, add: jax.Array | None = None) -> jax.Array:
    """``act(x) @ w + b``, act = ReLU if ``relu_in`` else the identity, plus ``add`` (the output's
    shape) if given: a chain of one layer."""
    return chain_forward([(x, 0, x.shape[-1])], [{"w": w, "b": b}], relu_in, keep=False, add=add)[0]


def backward(x: jax.Array, w: jax.Array, g: jax.Array, relu_in: bool, need_dx: bool, need_params: bool):
    """Gradients of ``forward`` for the output gradient ``g``: (dx, dw, db), None where not asked."""
    part = "" if need_dx and need_params else "_input" if need_dx else "_params"
    name = "riskmarl_dense_backward" + ("_relu" if relu_in else "") + part
    outs = ([jax.ShapeDtypeStruct(x.shape, x.dtype)] if need_dx else []) + (
        [jax.ShapeDtypeStruct(w.shape, w.dtype), jax.ShapeDtypeStruct(w.shape[1:], w.dtype)] if need_params else [])
    res = iter(jax.ffi.ffi_call(name, outs, vmap_method="expand_dims")(x, w, g))
    dx = next(res) if need_dx else None
    return (dx, *res) if need_params else (dx, None, None)


def gumbel_applies(key: jax.Array, dtype) -> bool:
    """Whether ``gumbel`` takes this draw: a raw (2,) uint32 key (vmap adds the batch axes) for
    float32 noise on the CPU backend, and the kernels available."""
    return key.shape == (2,) and key.dtype == jnp.uint32 and _native((dtype,))


def gumbel(key: jax.Array, n: int) -> jax.Array:
    """``n`` draws of ``riskmarl.prng.gumbel``'s noise from the raw key ``key``."""
    out = jax.ShapeDtypeStruct((n,), jnp.float32)
    return jax.ffi.ffi_call("riskmarl_gumbel", out, vmap_method="expand_dims")(key)
