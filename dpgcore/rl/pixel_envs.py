r"""Observations from pixels for InvertedPendulum: the camera frame or its VAE encoding, plus the measurements.

As in Kendall et al. (2018), where DDPG saw a camera image plus the car's speed
and steering, the agent here sees ``[image features, measurements]``: the image
features are the frame of :func:`dpgcore.pixels.render` (raw pixels in [0, 1])
or the mean of a frozen VAE encoder (:mod:`dpgcore.rl.vae`), and the measurements are the joint
velocities ``qvel`` (one frame shows positions, never velocities).

``PixelObservation`` is the Gymnasium wrapper; ``ObservationSpec`` is the
picklable recipe that :func:`dpgcore.rl.train` applies to its
environments (``obs_wrapper=``, or a :class:`dpgcore.rl.sweep.Run`'s ``obs``), so runs
can go to worker processes.

References:
  Kendall et al. (2018), Learning to Drive in a Day. arXiv:1807.00412.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import gymnasium as gym
import numpy as np

from dpgcore import _validate, pixels
from dpgcore.rl.envs import make_env, set_sim_state
from dpgcore.rl.vae import VAEParams, _check_vae, _price_training, _sizes, encode_numpy, host_vae, train_vae

__all__ = ["OBSERVATIONS", "PixelObservation", "ObservationSpec", "FrameData", "collect_frames", "make_observation_spec"]

OBSERVATIONS = ("state", "pixels", "vae")
PIXEL_ENVS = ("InvertedPendulum-v5",)  # the environments pixels.render draws

# What collecting frames is priced at, per frame (a random step and a render), measured with margin.
_FRAME_SECONDS = 5e-5


class PixelObservation(gym.ObservationWrapper):
    """``[features(render(qpos)), qvel]`` in float32, with features the raw pixels (``vae=None``) or the VAE mean.

    Raises:
      ValueError: for an environment whose ``qpos`` is not (cart x, pole angle), i.e. not InvertedPendulum.
    """

    def __init__(self, env: gym.Env, vae: VAEParams | None = None):
        _validate.instance(env, "env", gym.Env, 'make_env("InvertedPendulum-v5")')
        if vae is not None:
            image_size, _ = _check_vae(vae, "vae")
            if image_size != pixels.HEIGHT * pixels.WIDTH:
                raise ValueError(f"vae must encode {pixels.HEIGHT} x {pixels.WIDTH} frames of pixels.render "
                                 f"({pixels.HEIGHT * pixels.WIDTH} inputs), got an encoder of {image_size} inputs")
        super().__init__(env)
        base = env.unwrapped
        if not (hasattr(base, "data") and np.shape(base.data.qpos) == (2,)):
            raise ValueError(
                f"pixel observations need InvertedPendulum's qpos = (cart x, pole angle), got {env.spec.id if env.spec else env}; "
                "use InvertedPendulum-v5"
            )
        self.vae = None if vae is None else host_vae(vae)
        n_features = pixels.HEIGHT * pixels.WIDTH if vae is None else int(np.shape(self.vae.decoder[0][0])[0])
        size = n_features + np.shape(base.data.qvel)[0]
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self._inner_shape = getattr(env.observation_space, "shape", None)

    def features(self, qpos) -> np.ndarray:
        """The image part of the observation for joint positions ``qpos`` (``(2,)``: cart x, pole angle)."""
        qpos = _validate.array(qpos, "qpos", shape=(2,), shape_text="(2,), cart x and pole angle")
        x = pixels.frames_to_inputs(pixels.render(qpos))
        return x if self.vae is None else encode_numpy(self.vae, x)

    def observation(self, observation):
        """The pixel observation of the simulator's current state; ``observation`` is the wrapped environment's own
        (checked, then replaced: the image is drawn from the simulator, not from it)."""
        try:  # once per environment step: a finite ndarray of the wrapped env's shape skips the full check
            fast = (type(observation) is np.ndarray and observation.shape == self._inner_shape
                    and math.isfinite(observation.dot(observation)))
        except (TypeError, ValueError):
            fast = False
        if not fast:
            _validate.array(observation, "observation", shape=self._inner_shape, shape_text="the wrapped env's observation")
        data = self.env.unwrapped.data
        return np.concatenate([self.features(data.qpos), np.asarray(data.qvel, np.float32)]).astype(np.float32)


class ObservationSpec:
    """A picklable recipe for :class:`PixelObservation`: ``spec(env)`` wraps ``env``; ``str(spec)`` is its name."""

    def __init__(self, kind: str, vae: VAEParams | None = None):
        if not isinstance(kind, str) or kind not in ("pixels", "vae"):
            raise ValueError(f"kind must be 'pixels' or 'vae', got {_validate.show(kind)}; 'state' needs no wrapper (pass None)")
        if (kind == "vae") != (vae is not None):
            raise ValueError("kind 'vae' needs the trained VAE's parameters (vae=...), and 'pixels' takes none")
        if vae is not None:
            _check_vae(vae, "vae")
        self.kind = kind
        self.vae = None if vae is None else host_vae(vae)

    def __call__(self, env: gym.Env) -> PixelObservation:
        return PixelObservation(env, self.vae)

    def __str__(self) -> str:
        return self.kind

    __repr__ = __str__


class FrameData(NamedTuple):
    frames: np.ndarray  # (N, H, W) uint8
    qpos: np.ndarray  # (N, 2)
    qvel: np.ndarray  # (N, 2)


def collect_frames(n_frames: int, seed: int, env_id: str = "InvertedPendulum-v5", cart_spread: float = 0.9) -> FrameData:
    """Frames of random-policy episodes, each started at a cart position drawn uniformly from ``[-cart_spread, cart_spread]``.

    The paper pretrained its VAE on frames from random episodes; a random policy
    drops the pole within a few dozen steps, so the episodes here start along the
    whole rail, or the frames would only ever show the cart near the middle.

    Args:
      n_frames: how many frames (>= 1); seed: for the episodes' starts and the actions.
    """
    n_frames, seed, env_id = _check_frames(n_frames, seed, env_id)
    cart_spread = _validate.probability(cart_spread, "cart_spread", what="the rail is [-1, 1]")
    rng = np.random.default_rng(seed)
    env = make_env(env_id)
    qpos, qvel = [], []
    env.reset(seed=int(seed))
    while len(qpos) < n_frames:
        env.reset()
        base = env.unwrapped
        start = np.array(base.data.qpos) + [rng.uniform(-cart_spread, cart_spread), 0.0]
        set_sim_state(env, np.concatenate([start, base.data.qvel]))
        done = False
        while not done and len(qpos) < n_frames:
            qpos.append(np.array(base.data.qpos))
            qvel.append(np.array(base.data.qvel))
            _, _, terminated, truncated, _ = env.step(rng.uniform(env.action_space.low, env.action_space.high))
            done = terminated or truncated
    env.close()
    qpos, qvel = np.array(qpos), np.array(qvel)
    return FrameData(pixels.render(qpos), qpos, qvel)


def make_observation_spec(obs: str, seed: int = 0, n_frames: int = 4000, latent_dim: int = 4, vae_steps: int = 2000,
                          env_id: str = "InvertedPendulum-v5") -> ObservationSpec | None:
    """The wrapper recipe for ``obs`` in :data:`OBSERVATIONS`: None for "state"; for "vae", a VAE is first trained
    (``vae_steps`` Adam steps on ``n_frames`` frames of :func:`collect_frames`, both from ``seed``)."""
    _validate.choice(obs, "obs", OBSERVATIONS)
    # every argument is checked, whichever obs uses it: a typo in one "state" does not read is still a typo
    n_frames, seed, env_id = _check_frames(n_frames, seed, env_id, pixel_env=obs != "state")
    image_size, latent_dim, hidden = _sizes(pixels.HEIGHT * pixels.WIDTH, latent_dim, 128)  # train_vae's default hidden
    vae_steps = _validate.count(vae_steps, "vae_steps", what="Adam steps of the VAE")
    _price_training(vae_steps, 128, hidden, image_size, latent_dim,
                    {"steps": "vae_steps", "batch_size": "batch_size", "hidden": "hidden"})
    if obs == "state":
        return None
    if obs == "pixels":
        return ObservationSpec("pixels")
    data = collect_frames(n_frames, seed, env_id)
    return ObservationSpec("vae", train_vae(data.frames, latent_dim, vae_steps, seed).params)


def _check_frames(n_frames, seed, env_id, pixel_env: bool = True) -> tuple[int, int, str]:
    n_frames = _validate.count(n_frames, "n_frames", what="frames to collect")
    seed = _validate.seed(seed)
    if pixel_env:
        env_id = _validate.choice(env_id, "env_id", PIXEL_ENVS)
    else:
        _validate.string(env_id, "env_id", empty=False, what="a Gymnasium environment id")
    _validate.work(n_frames * _FRAME_SECONDS, "n_frames", n_frames, "collecting the frames")
    _validate.fits(n_frames * (pixels.HEIGHT * pixels.WIDTH + 8 * 4), "n_frames", n_frames, "the frames", itemsize=1)
    return n_frames, seed, env_id
