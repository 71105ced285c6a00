"""Multilayer perceptrons as pure functions over parameter pytrees, in float32.

An MLP is a list of ``(W, b)`` pairs; ``mlp_init`` draws them as PyTorch's
default does (uniform in +-1/sqrt(fan_in)), ``mlp_apply`` is ReLU between
layers and linear at the end. The actor squashes with tanh and scales to the
action bounds; the critic takes ``concat(obs, action)`` and returns a scalar.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import _validate

__all__ = ["mlp_init", "mlp_apply", "mlp_apply_numpy", "actor_init", "actor_apply", "critic_init", "critic_apply",
           "actor_apply_numpy", "host_params"]

DTYPE = jnp.float32
_F32_MAX = float(np.finfo(np.float32).max)
_HIDDEN_EXAMPLE = "such as (64, 64)"


def mlp_init(key, sizes) -> list:
    """Parameters of an MLP with layer widths ``sizes`` (input first), float32.

    Raises:
      ValueError: ``key`` not a jax.random key, ``sizes`` not a sequence of at least two widths >= 1, or parameters
        larger than :data:`dpgcore._validate.MEMORY_BUDGET_BYTES`.
    """
    key = _validate.key(key)
    sizes = _widths(sizes, "sizes", minimum_length=2, example="such as (3, 64, 64, 1)")
    _price(sizes, {"sizes": max(sizes)}, 1)
    return _mlp_init(key, sizes)


def _mlp_init(key, sizes) -> list:
    params = []
    for k, (fan_in, fan_out) in zip(jax.random.split(key, len(sizes) - 1), zip(sizes[:-1], sizes[1:])):
        kw, kb = jax.random.split(k)
        bound = 1.0 / np.sqrt(fan_in)
        params.append(
            (
                jax.random.uniform(kw, (fan_in, fan_out), DTYPE, -bound, bound),
                jax.random.uniform(kb, (fan_out,), DTYPE, -bound, bound),
            )
        )
    return params


def mlp_apply(params, x):
    """ReLU hidden layers, linear output; ``x`` of shape ``(..., sizes[0])``.

    Under ``jax.jit`` the checks (the layers' shapes, ``x``'s last axis) run once, when it traces; a concrete ``x`` is
    also checked for NaN and inf.
    """
    sizes = _check_params(params, "params")
    _check_input(x, "x", sizes[0], "(..., sizes[0])")
    return _mlp_apply(params, x)


def _mlp_apply(params, x):
    for W, b in params[:-1]:
        x = jax.nn.relu(x @ W + b)
    W, b = params[-1]
    return x @ W + b


def actor_init(key, obs_dim: int, action_dim: int, hidden=(64, 64)) -> list:
    """An actor MLP ``obs_dim -> *hidden -> action_dim`` (:func:`mlp_init`).

    Raises:
      ValueError: ``obs_dim`` or ``action_dim`` not an integer >= 1, ``hidden`` not a sequence of widths >= 1, or
        parameters larger than :data:`dpgcore._validate.MEMORY_BUDGET_BYTES`.
    """
    key = _validate.key(key)
    obs_dim, action_dim, hidden = _dims(obs_dim, action_dim, hidden)
    sizes = (obs_dim, *hidden, action_dim)
    _price(sizes, {"obs_dim": obs_dim, "action_dim": action_dim, "hidden": max(hidden, default=0)}, 1)
    return _mlp_init(key, sizes)


def actor_apply(params, obs, action_scale, action_offset):
    r""":math:`\mu(s) = \text{offset} + \text{scale}\cdot\tanh(\mathrm{MLP}(s))`, inside the action box.

    ``action_scale`` and ``action_offset``: numbers or ``(action_dim,)`` arrays, ``action_scale`` positive. Checked
    once when traced under ``jax.jit``.
    """
    sizes = _check_params(params, "params")
    _check_input(obs, "obs", sizes[0], "(..., obs_dim)")
    _check_box(action_scale, action_offset, sizes[-1])
    return action_offset + action_scale * jnp.tanh(_mlp_apply(params, obs))


def critic_init(key, obs_dim: int, action_dim: int, hidden=(64, 64), n_critics: int = 1) -> list:
    """``n_critics`` independent critics, stacked on a leading axis of every leaf.

    Raises:
      ValueError: a size that is not an integer >= 1, ``hidden`` not a sequence of widths >= 1, or parameters larger
        than :data:`dpgcore._validate.MEMORY_BUDGET_BYTES`.
    """
    key = _validate.key(key)
    obs_dim, action_dim, hidden = _dims(obs_dim, action_dim, hidden)
    n_critics = _validate.count(n_critics, "n_critics", what="independent critics")
    sizes = (obs_dim + action_dim, *hidden, 1)
    _price(sizes, {"obs_dim": obs_dim, "action_dim": action_dim, "hidden": max(hidden, default=0), "n_critics": n_critics},
           n_critics)
    keys = jax.random.split(key, n_critics)
    return jax.vmap(lambda k: _mlp_init(k, sizes))(keys)


def critic_apply(params, obs, action):
    """Q-values of every stacked critic: ``(n_critics, ...)``; ``obs`` ``(..., obs_dim)``, ``action`` ``(..., action_dim)``.

    Checked once when traced under ``jax.jit``; concrete inputs are also checked for NaN and inf.
    """
    sizes = _check_params(params, "params", stacked=True)
    for name, value in (("obs", obs), ("action", action)):
        _check_input(value, name, None, f"(..., {name}_dim)")
    if tuple(obs.shape[:-1]) != tuple(action.shape[:-1]) or obs.shape[-1] + action.shape[-1] != sizes[0]:
        raise ValueError(f"obs and action must share their leading dims and have obs_dim + action_dim = {sizes[0]} entries "
                         f"on their last axes together (the critic's input), got obs {tuple(obs.shape)} and action "
                         f"{tuple(action.shape)}")
    x = jnp.concatenate([obs, action], axis=-1)
    return jax.vmap(lambda p: _mlp_apply(p, x)[..., 0])(params)


def mlp_apply_numpy(params, x: np.ndarray) -> np.ndarray:
    """:func:`mlp_apply` in numpy on host parameters (:func:`host_params`), ``x`` as given (float32 from the callers)."""
    sizes = _check_params(params, "params")
    _check_input(x, "x", sizes[0], "(..., sizes[0])")
    return _mlp_apply_numpy(params, x)


def _mlp_apply_numpy(params, x: np.ndarray) -> np.ndarray:
    for W, b in params[:-1]:
        x = np.maximum(x @ W + b, 0.0)
    W, b = params[-1]
    return x @ W + b


def actor_apply_numpy(params, obs: np.ndarray, action_scale: np.ndarray, action_offset: np.ndarray) -> np.ndarray:
    """:func:`actor_apply` in numpy, for acting on the host without a device round trip per step.

    Called once per environment step, so it checks what comes out: an action of the expected width with finite
    entries (NaN or inf in ``obs`` or ``params`` makes the action NaN, so it cannot pass unseen). Any failure, or an
    action that fails that check, runs the full checks of every argument, which name the one at fault.
    """
    try:
        obs32 = obs.astype(np.float32)
        out = action_offset + action_scale * np.tanh(_mlp_apply_numpy(params, obs32))
        # ReLU can turn an inf input into a finite action, so the input is checked too; for one observation (every
        # step) by one squared norm of each: NaN or inf anywhere makes it NaN or inf
        n_out = params[-1][1].shape[-1]
        if obs32.ndim == 1:
            ok = out.shape == (n_out,) and math.isfinite(out.dot(out) + obs32.dot(obs32))
        else:
            ok = out.shape[-1] == n_out and np.isfinite(out).all() and np.isfinite(obs32).all()
    except Exception:  # noqa: BLE001 - whatever it was, the full checks below name the argument
        ok = False
    if ok:
        return out
    sizes = _check_params(params, "params")
    _check_input(obs, "obs", sizes[0], "(..., obs_dim)", float32=True)
    _check_box(action_scale, action_offset, sizes[-1])
    _check_finite_params(params, "params")
    obs = np.asarray(obs, np.float32)
    out = action_offset + action_scale * np.tanh(_mlp_apply_numpy(params, obs))
    if not np.isfinite(out).all():
        raise ValueError("actor_apply_numpy's action is not finite although params, obs, action_scale and action_offset "
                         "are: obs or action_scale too large for float32?")
    return out


def host_params(params):
    """A numpy copy of a parameter pytree, for :func:`actor_apply_numpy` on the host."""
    leaves = jax.tree_util.tree_leaves(params)
    if not leaves or not all(_validate._is_array(leaf) for leaf in leaves):
        raise ValueError(f"params must be a pytree of arrays, network parameters such as actor_init's, got "
                         f"{_validate.show(params)}")
    return jax.tree_util.tree_map(np.asarray, params)


# ------------------------------------------------------------------------------------------------ the doors' checks


def _widths(value, name: str, minimum_length: int = 0, example: str = _HIDDEN_EXAMPLE) -> tuple:
    """A sequence of layer widths, each an integer >= 1, as a tuple."""
    if not isinstance(value, (tuple, list, np.ndarray)) or isinstance(value, np.ndarray) and value.ndim != 1:
        raise ValueError(f"{name} must be a sequence of layer widths, {example}, got {_validate.show(value)}")
    if len(value) < minimum_length:
        raise ValueError(f"{name} must hold at least {minimum_length} layer widths, {example}, got {tuple(value)!r}")
    try:
        return tuple(_validate.integer(w, name, 1) for w in value)
    except ValueError:
        raise ValueError(f"{name} must be a sequence of layer widths, each an integer >= 1, {example}, got "
                         f"{_validate.show(value)}") from None


def _dims(obs_dim, action_dim, hidden) -> tuple:
    return (_validate.count(obs_dim, "obs_dim"), _validate.count(action_dim, "action_dim"),
            _widths(hidden, "hidden"))


def _price(sizes: tuple, named: dict, copies: int) -> None:
    """Refuse parameters over the memory budget, naming the largest of the sizes that set them."""
    n = copies * sum(float(a) * b + b for a, b in zip(sizes[:-1], sizes[1:]))
    name = max(named, key=named.get)
    _validate.fits(n, name, named[name], f"the network's {n:.3g} float32 parameters", itemsize=4)


def _check_params(params, name: str, stacked: bool = False) -> tuple:
    """An MLP's ``[(W, b), ...]`` (stacked: every leaf with a leading critic axis); returns the layer widths.

    Shapes only (they are known under ``jax.jit`` too); values are not read.
    """
    lead = 1 if stacked else 0
    what = "stacked critics' parameters, from critic_init" if stacked else "an MLP's [(W, b), ...], from mlp_init or actor_init"
    if not isinstance(params, (list, tuple)) or not params:
        raise ValueError(f"{name} must be {what}, got {_validate.show(params)}")
    sizes, n = None, None
    for i, layer in enumerate(params):
        if not (isinstance(layer, (list, tuple)) and len(layer) == 2 and all(_validate._is_array(a) for a in layer)):
            raise ValueError(f"{name} must be {what}; layer {i} is {_validate.show(layer)}")
        W, b = layer
        if W.ndim != 2 + lead or b.ndim != 1 + lead or W.shape[-1] != b.shape[-1] or (
                sizes is not None and W.shape[-2] != sizes[-1]) or (lead and n is not None and W.shape[0] != n):
            raise ValueError(f"{name} must be {what}; layer {i} has W {tuple(W.shape)} and b {tuple(b.shape)}, which do "
                             "not chain")
        if getattr(W.dtype, "kind", "") not in "f" or getattr(b.dtype, "kind", "") not in "f":
            raise ValueError(f"{name} must hold floating-point arrays; layer {i} has dtypes {W.dtype} and {b.dtype}")
        n = W.shape[0] if lead else None
        sizes = (W.shape[-2], W.shape[-1]) if sizes is None else (*sizes, W.shape[-1])
    return sizes


def _check_finite_params(params, name: str) -> None:
    for i, (W, b) in enumerate(params):
        if not (_validate._is_tracer(W) or _validate._is_tracer(b)) and not (np.isfinite(W).all() and np.isfinite(b).all()):
            raise ValueError(f"{name} must be finite; layer {i} holds NaN or inf (did training diverge?)")


def _check_input(x, name: str, width, shape_text: str, float32: bool = False) -> None:
    """An input ``(..., width)``: shape always, NaN and inf when its values are known (not a jax tracer)."""
    if _validate._is_tracer(x):
        _validate.array(x, name)
        shape = tuple(x.shape)
    else:
        arr = _validate.array(x, name, what="the network's input")
        shape = arr.shape
        if float32 and arr.size and not np.abs(arr).max() <= _F32_MAX:
            raise ValueError(f"{name} must fit in float32 (|entries| <= {_F32_MAX:.3g}), got an entry of {np.abs(arr).max():.3g}")
    if len(shape) == 0 or (width is not None and shape[-1] != width):
        need = f"{shape_text} with {width} entries on its last axis" if width is not None else f"{shape_text}, at least 1-D"
        raise ValueError(f"{name} must have shape {need}, got {shape}")


def _check_box(action_scale, action_offset, action_dim: int) -> None:
    """``action_scale`` (positive) and ``action_offset``: numbers or ``(action_dim,)``; values only when known."""
    for name, value in (("action_scale", action_scale), ("action_offset", action_offset)):
        if _validate._is_tracer(value):
            _validate.array(value, name)
            arr = None
            shape = tuple(value.shape)
        else:
            arr = _validate.array(value, name, what="the action box")
            shape = arr.shape
        if shape not in ((), (action_dim,)):
            raise ValueError(f"{name} must be a number or have shape (action_dim,) = ({action_dim},), got {shape}")
        if name == "action_scale" and arr is not None and not (arr > 0).all():
            raise ValueError(f"action_scale must be positive, (high - low) / 2 of the action box, got {arr.tolist()}")
