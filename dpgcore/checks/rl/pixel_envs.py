"""Checks for notebook 13's Exercise 13.4, over :mod:`dpgcore.rl.pixel_envs` and :mod:`dpgcore.rl.vae`: the observation
the agent sees, the encoder's mean of the rendered frame followed by the measurements.
"""

from __future__ import annotations

import jax
import numpy as np

from dpgcore import pixels
from dpgcore.checks._base import call_on_copies, compare, diagnose, exercise_check, finite_numbers, passed
from dpgcore.rl import vae
from dpgcore.rl.networks import mlp_apply_numpy

__all__ = ["encode_observation"]

# the encoder's float32 output in numpy against jax: a latent near zero is a difference of 256-term float32 sums,
# measured at 1e-4 relative at the comparison's floor; every wrong answer named below is off by more than 1e-1
ENCODER_FLOAT32 = 1e-3


@exercise_check
def encode_observation(student_fn, vae_params, seed: int = 134) -> None:
    r"""Exercise 13.4: ``student_fn(vae_params, qpos, qvel)`` is the wrapped observation ``[encoder mean of the frame, qvel]``.

    Checked with the notebook's VAE and with a fresh random one, on fresh joint states.
    """
    label = "13.4"
    rng = np.random.default_rng(seed)
    latent_dim = int(np.shape(vae_params.decoder[0][0])[0])
    fresh = vae.vae_init(jax.random.key(seed), pixels.HEIGHT * pixels.WIDTH, latent_dim + 1, hidden=32)
    worst = 0.0
    for params in (vae_params, fresh):
        host = vae.host_vae(params)
        for _ in range(3):
            qpos = rng.uniform([-0.9, -0.2], [0.9, 0.2])
            qvel = rng.normal(size=2)
            image = pixels.render(qpos)
            expected = np.concatenate([vae.encode_numpy(host, pixels.frames_to_inputs(image)), qvel])
            yours = call_on_copies(label, student_fn, params, qpos, qvel, names=["vae_params", "qpos", "qvel"])
            k = np.shape(host.decoder[0][0])[0]
            out = lambda x: np.asarray(mlp_apply_numpy(host.encoder, np.asarray(x, np.float32)), np.float64)  # noqa: E731
            flat = image.reshape(-1)
            hint = diagnose(yours, expected, [
                (lambda: np.concatenate([out(flat)[:k], qvel]), "The VAE was trained on pixels in [0, 1]: divide the uint8 "
                                                                "frame by 255."),
                (lambda: np.concatenate([out(image.T.reshape(-1) / 255.0)[:k], qvel]),
                 "Flatten the frame row by row (image.reshape(-1)), as in training: yours went column by column."),
                (lambda: np.concatenate([out(flat / 255.0)[k:], qvel]), "You took the log-variance half of the encoder's "
                                                                        "output: the mean comes first."),
                (lambda: np.concatenate([out(flat / 255.0)[:k], qpos]),
                 "The measurements are the velocities qvel: the frame already shows the positions."),
                (lambda: np.concatenate([qvel, out(flat / 255.0)[:k]]), "The order is the latent mean first, then qvel."),
                (lambda: np.concatenate([out(flat / 255.0)[:k], qpos, qvel]), "Only the velocities are appended: the frame "
                                                                              "already shows the positions."),
                (lambda: np.concatenate([out(flat / 255.0), qvel]), "You kept the whole encoder output: the observation uses "
                                                                    "its first half, the mean."),
                (lambda: np.concatenate([out(flat / 127.5 - 1.0)[:k], qvel]), "The VAE was trained on pixels in [0, 1]: "
                                                                               "divide the uint8 frame by 255."),
                (lambda: out(flat / 255.0)[:k], "Append the measurements qvel: a single frame cannot show velocities."),
            ], ENCODER_FLOAT32, pointer="Render the frame from qpos, scale it as the VAE saw it in training, encode, and "
                                        "append the measurements.")
            if np.shape(yours) == expected.shape and finite_numbers(yours):  # else compare below says what is wrong
                again = call_on_copies(label, student_fn, params, qpos, qvel, names=["vae_params", "qpos", "qvel"])
                compare(label, f"observation at qpos {np.round(qpos, 3)}, a second call", again, yours, 1e-9,
                        "Two calls with the same qpos and qvel gave different observations. The agent needs a "
                        "deterministic encoding: use the encoder's mean, not a sample of z.")
            worst = max(worst, compare(label, f"observation at qpos {np.round(qpos, 3)}", yours, expected, ENCODER_FLOAT32, hint,
                                       describe=lambda i: (f"latent coordinate {i[0]}" if i[0] < k else f"measurement {i[0] - k}")))
    passed(label, worst)
