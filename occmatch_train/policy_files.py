"""Policies from other libraries, rolled out by :func:`~occmatch_train.rollout.collect_episodes`.

:func:`load_policy` reads a policy that is not an ``occmatch_train`` run and returns a
:class:`FilePolicy`, which the rollout drives through its ``make_actor`` hook. Three
kinds (told apart by :func:`policy_kind`):

- ``"sb3"``: a Stable-Baselines3 ``.zip`` (any algorithm with a continuous action
  space: PPO, A2C, SAC, TD3, ...; the optional ``sb3`` extra). Its policy network is
  rebuilt from the file's ``policy_class`` and ``policy_kwargs`` and loaded from its
  ``policy.pth``; it acts with :meth:`BasePolicy.predict`, which clips (or unsquashes)
  the actions to the action space as SB3 does, and it can sample (SB3's
  ``deterministic=False``). The observations are those of the environment, or, with
  ``vec_normalize``, normalised by the ``VecNormalize`` statistics saved with the
  policy (``VecNormalize.save``).
- ``"torchscript"``: a module saved with ``torch.jit.save``, called on a float32
  observation batch of shape (n, obs_dim) and returning actions (n, act_dim).
- ``"callable"``: ``module:function`` (imported by name, ``module`` from ``sys.path``),
  called on the float64 numpy observation batch (n, obs_dim) and returning an array of
  actions (n, act_dim).

The TorchScript and callable kinds act deterministically: they cannot sample, so an
evaluation skips its stochastic mode for them (:attr:`FilePolicy.no_sampling`).
Every kind gets the raw observations of the environment (never the bundled expert's
normalised ones). A policy is called once when loaded, on a reset observation of the
environment, so a wrong observation or action dimension is refused at once.

Loading an SB3 ``.zip`` or a ``VecNormalize`` file unpickles objects they hold, and a
pickle can run any code: load only files you trust. The ``VecNormalize`` file is read
only when it is named.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import json
import re
import time
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .config import SB3_MISSING, config_values
from .envs import RunningNormalizer, make_env
from .threads import limit_threads

__all__ = [
    "POLICY_KINDS",
    "FilePolicy",
    "load_policy",
    "policy_kind",
    "rollout_main",
    "write_policy_episodes",
]

#: The kinds of :func:`load_policy` (``"auto"`` tells them apart by :func:`policy_kind`).
POLICY_KINDS = ("sb3", "torchscript", "callable")

_CALLABLE = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_][\w.]*$")

_WHAT = "--policy takes a Stable-Baselines3 .zip, a TorchScript file or module:function"


@dataclass(frozen=True, eq=False)
class FilePolicy:
    """A policy of another library, which the rollout drives through :meth:`make_actor`.

    :func:`~occmatch_train.rollout.collect_episodes` takes it as its ``policy`` with
    ``normalizer=None``: it gets the raw observations.

    Attributes
    ----------
    kind : str
        One of :data:`POLICY_KINDS`.
    source : str
        The file or ``module:function`` it was loaded from.
    obs_dim, act_dim : int
        The dimensions of the environment it was checked against.
    no_sampling : str or None
        Why the policy cannot sample actions (None: it can, ``make_actor(False, ...)``).
    info : dict
        JSON-ready description: ``kind``, ``source``, ``sha256`` of a file (a
        callable: ``module_file``), and for SB3 ``policy_class``, ``sb3_version``,
        ``num_timesteps`` (its training steps), ``vec_normalize`` and
        ``vec_normalize_sha256``.
    """

    kind: str
    source: str
    obs_dim: int
    act_dim: int
    no_sampling: str | None
    info: dict
    _act: Callable = field(repr=False)
    _start_sampling: Callable | None = field(default=None, repr=False)

    def make_actor(self, deterministic: bool, generator=None) -> Callable:
        """The function the rollout calls on each observation batch.

        Parameters
        ----------
        deterministic : bool
            Act with the policy's deterministic action; False samples (SB3 only).
        generator : torch.Generator, optional
            Seeds the sampling (one draw from it, or from torch's global generator), so
            a stochastic rollout is reproducible; torch's global state is left alone.

        Returns
        -------
        callable
            ``actor(obs)``: raw observations (n, obs_dim) float64 to actions
            (n, act_dim) float32.

        Raises
        ------
        ValueError
            If ``deterministic`` is False and the policy cannot sample.
        """
        if not deterministic and self.no_sampling is not None:
            raise ValueError(f"policy {self.source!r} cannot sample actions: {self.no_sampling}")
        state = None
        if not deterministic:
            seed = int(torch.randint(0, 2**62, (1,), generator=generator).item())
            state = torch.Generator().manual_seed(seed).get_state()
            if self._start_sampling is not None:
                with torch.random.fork_rng(devices=[]):
                    torch.set_rng_state(state)
                    self._start_sampling()
                    state = torch.get_rng_state()

        def actor(obs: np.ndarray) -> np.ndarray:
            nonlocal state
            if state is None:
                return self._call(obs, True)
            with torch.random.fork_rng(devices=[]):
                torch.set_rng_state(state)
                act = self._call(obs, False)
                state = torch.get_rng_state()
            return act

        return actor

    def _call(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        try:
            act = self._act(obs, deterministic)
        except Exception as exc:  # the policy's own code: one line that names it
            raise ValueError(
                f"policy {self.source!r} failed on an observation batch of shape "
                f"{obs.shape}: {_last_line(exc)}"
            ) from exc
        if isinstance(act, torch.Tensor):
            act = act.detach().cpu().numpy()
        try:
            act = np.asarray(act, dtype=np.float32)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"policy {self.source!r} returned {type(act).__name__}, not an array of "
                f"actions ({exc})"
            ) from exc
        return act


def _last_line(exc: BaseException) -> str:
    """``exc`` in one line: its last non-empty line, prefixed by its type unless that line
    names one (TorchScript's errors end with the error itself)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    last = lines[-1] if lines else ""
    if re.match(r"^\w+(Error|Exception|Warning)\b", last):
        return last
    return f"{type(exc).__name__}: {last}" if last else type(exc).__name__


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def policy_kind(spec: str) -> str:
    """The kind of policy that ``spec`` names.

    Parameters
    ----------
    spec : str
        A file, or ``module:function``.

    Returns
    -------
    str
        ``"sb3"`` (a zip archive holding ``data`` and ``policy.pth``), ``"torchscript"``
        (a zip archive holding TorchScript code) or ``"callable"`` (``module:function``,
        not an existing file).

    Raises
    ------
    FileNotFoundError
        If ``spec`` is neither an existing file nor of the form ``module:function``.
    ValueError
        If the file is a directory, a ``torch.save`` file, or none of the kinds.
    """
    path = Path(spec)
    if path.is_dir():
        raise ValueError(
            f"policy {spec!r} is a directory: for an occmatch_train run or expert directory "
            f"use evaluate RUN_DIR; {_WHAT}"
        )
    if not path.exists():
        if _CALLABLE.match(spec):
            return "callable"
        raise FileNotFoundError(f"policy file {spec!r} does not exist ({_WHAT})")
    names = []
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
    if "data" in names and "policy.pth" in names:
        return "sb3"
    if any("/code/" in name for name in names):
        return "torchscript"
    if any(name.endswith("data.pkl") for name in names):
        raise ValueError(
            f"policy {spec!r} is a torch.save file, not a TorchScript module (save one with "
            "torch.jit.save(torch.jit.script(module), FILE)); for an occmatch_train policy.pt "
            "use evaluate RUN_DIR"
        )
    raise ValueError(
        f"cannot tell what kind of policy {spec!r} is: not a Stable-Baselines3 .zip nor a "
        f"TorchScript module ({_WHAT})"
    )


def load_policy(
    spec,
    env_id: str,
    *,
    kind: str = "auto",
    vec_normalize=None,
) -> FilePolicy:
    """Load a policy of another library for ``env_id`` and check it acts there.

    Parameters
    ----------
    spec : str or path-like
        A Stable-Baselines3 ``.zip``, a TorchScript file, or ``module:function``.
    env_id : str
        The Gymnasium environment it acts in (its observation and action dimensions
        are checked: the policy is called once on a reset observation).
    kind : {"auto", "sb3", "torchscript", "callable"}
        ``"auto"``: told apart by :func:`policy_kind`.
    vec_normalize : path-like, optional
        Stable-Baselines3 ``VecNormalize`` statistics (``VecNormalize.save``) that the
        SB3 policy's observations are normalised by. A pickle: loading it runs code
        from the file.

    Returns
    -------
    FilePolicy
        Usable as the ``policy`` of :func:`~occmatch_train.rollout.collect_episodes`
        with ``normalizer=None``.

    Raises
    ------
    FileNotFoundError
        A missing file.
    ValueError
        An unknown kind, a file that is not of its kind, ``vec_normalize`` for another
        kind than SB3, a missing ``stable_baselines3`` package, a policy whose spaces or
        actions do not fit ``env_id``, or one that fails on an observation batch.
    """
    spec = str(spec)
    if kind not in ("auto", *POLICY_KINDS):
        raise ValueError(f"policy kind must be one of {['auto', *POLICY_KINDS]}, got {kind!r}")
    if kind == "auto":
        kind = policy_kind(spec)
    elif kind != "callable" and not Path(spec).is_file():
        raise FileNotFoundError(f"policy file {spec!r} does not exist ({_WHAT})")
    if vec_normalize is not None and kind != "sb3":
        raise ValueError(
            f"vec_normalize holds the statistics of a Stable-Baselines3 policy; {spec!r} is "
            f"a {kind} policy"
        )
    env = make_env(env_id)
    try:
        obs_space, act_space = env.observation_space, env.action_space
        if len(obs_space.shape or ()) != 1 or len(act_space.shape or ()) != 1:
            raise ValueError(f"{env_id} does not have flat observations and actions")
        obs_dim, act_dim = int(obs_space.shape[0]), int(act_space.shape[0])
        start = None
        if kind == "sb3":
            act, start, info = _sb3(spec, env_id, env, vec_normalize)
            no_sampling = None
        elif kind == "torchscript":
            act, info = _torchscript(spec)
            no_sampling = "a TorchScript module maps observations to actions, with no sampling"
        else:
            act, info = _callable(spec)
            no_sampling = "a module:function policy maps observations to actions, with no sampling"
        probe, _ = env.reset(seed=0)
    finally:
        env.close()
    policy = FilePolicy(
        kind, spec, obs_dim, act_dim, no_sampling, {"kind": kind, **info}, act, start
    )
    probe = np.asarray(probe, dtype=np.float64)[None]
    out = policy.make_actor(True)(probe)
    if out.shape != (1, act_dim):
        raise ValueError(
            f"policy {spec!r} returned actions of shape {out.shape} for an observation "
            f"batch of shape {probe.shape}; the action space of {env_id} needs (1, {act_dim})"
        )
    return policy


def _sb3(spec: str, env_id: str, env, vec_normalize):
    """An SB3 policy's act function, what starts its sampling, and its description."""
    try:
        from gymnasium import spaces
        from stable_baselines3.common.save_util import load_from_zip_file
    except ImportError as exc:
        raise ValueError(f"policy {spec!r}: {SB3_MISSING} ({exc})") from None
    path = Path(spec)
    # callables that only training uses are not unpickled (they may not load across
    # versions); the spaces and the policy class are
    skip = {"learning_rate": 0.0, "lr_schedule": _zero, "clip_range": _zero}
    try:
        data, params, _ = load_from_zip_file(path, device="cpu", custom_objects=skip)
    except Exception as exc:
        reason = _last_line(exc)
        raise ValueError(f"{spec!r} is not a readable Stable-Baselines3 file: {reason}") from exc
    for key in ("policy_class", "observation_space", "action_space"):
        if not data or key not in data:
            raise ValueError(f"{spec!r} is not a Stable-Baselines3 model file (no {key!r})")
    if "policy" not in params:
        raise ValueError(f"{spec!r} holds no policy parameters (policy.pth)")
    obs_space, act_space = data["observation_space"], data["action_space"]
    if not isinstance(act_space, spaces.Box) or act_space.shape != env.action_space.shape:
        raise ValueError(
            f"policy {spec!r} acts in {act_space}; {env_id} has actions {env.action_space}"
        )
    if not isinstance(obs_space, spaces.Box) or obs_space.shape != env.observation_space.shape:
        raise ValueError(
            f"policy {spec!r} observes {obs_space}; {env_id} has observations "
            f"{env.observation_space}"
        )
    cls = data["policy_class"]
    kwargs = dict(data.get("policy_kwargs") or {})
    # on-policy algorithms pass use_sde beside policy_kwargs, off-policy ones inside
    if "use_sde" not in kwargs and "use_sde" in inspect.signature(cls).parameters:
        kwargs["use_sde"] = bool(data.get("use_sde", False))
    try:
        policy = cls(obs_space, act_space, _zero, **kwargs)
        policy.load_state_dict(params["policy"])
    except Exception as exc:
        raise ValueError(f"cannot rebuild the policy of {spec!r}: {_last_line(exc)}") from exc
    policy.set_training_mode(False)
    normalize = None
    info = {
        "source": spec,
        "sha256": _sha256(path),
        "policy_class": f"{cls.__module__}.{cls.__qualname__}",
        "sb3_version": _sb3_version(path),
        "vec_normalize": None if vec_normalize is None else str(vec_normalize),
    }
    if isinstance(data.get("num_timesteps"), int):
        info["num_timesteps"] = int(data["num_timesteps"])
    if vec_normalize is not None:
        normalize = _vec_normalize(Path(vec_normalize), env_id, spec)
        info["vec_normalize_sha256"] = _sha256(Path(vec_normalize))
    # gSDE: one exploration matrix per rollout, drawn as SB3 draws it when one starts
    start = policy.reset_noise if getattr(policy, "use_sde", False) else None

    def act(obs: np.ndarray, deterministic: bool) -> np.ndarray:
        if normalize is not None:
            obs = normalize(obs)
        actions, _ = policy.predict(obs, deterministic=deterministic)
        return actions

    return act, start, info


def _zero(_progress: float) -> float:
    return 0.0


def _sb3_version(path: Path) -> str | None:
    with zipfile.ZipFile(path) as archive:
        if "_stable_baselines3_version" in archive.namelist():
            return archive.read("_stable_baselines3_version").decode(errors="replace").strip()
    return None


def _vec_normalize(path: Path, env_id: str, spec: str) -> Callable:
    """The observation normalisation of saved ``VecNormalize`` statistics, frozen."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    if not path.is_file():
        raise FileNotFoundError(f"vec_normalize file {str(path)!r} does not exist")
    venv = DummyVecEnv([lambda: make_env(env_id)])
    try:
        stats = VecNormalize.load(str(path), venv)
    except (AssertionError, ValueError) as exc:
        raise ValueError(f"{str(path)!r} does not fit {env_id}: {_last_line(exc)}") from exc
    except Exception as exc:
        reason = _last_line(exc)
        raise ValueError(f"{str(path)!r} is not a readable VecNormalize file: {reason}") from exc
    finally:
        venv.close()
    if not isinstance(stats, VecNormalize):
        raise ValueError(f"{str(path)!r} holds a {type(stats).__name__}, not a VecNormalize")
    stats.training = False
    stats.norm_reward = False
    return stats.normalize_obs


def _torchscript(spec: str):
    """A TorchScript module's act function and its description."""
    path = Path(spec)
    try:
        with warnings.catch_warnings():
            # torch 2.9+ marks TorchScript deprecated; a user's file still loads
            warnings.simplefilter("ignore", DeprecationWarning)
            module = torch.jit.load(str(path), map_location="cpu")
    except Exception as exc:
        reason = _last_line(exc)
        raise ValueError(f"{spec!r} is not a loadable TorchScript module: {reason}") from exc
    module.eval()

    def act(obs: np.ndarray, deterministic: bool) -> np.ndarray:
        with torch.no_grad():
            out = module(torch.from_numpy(obs.astype(np.float32)))
        if not isinstance(out, torch.Tensor):
            raise TypeError(f"the module returned {type(out).__name__}, not a tensor of actions")
        return out.numpy()

    return act, {"source": spec, "sha256": _sha256(path)}


def _callable(spec: str):
    """A ``module:function``'s act function and its description."""
    if not _CALLABLE.match(spec):
        raise ValueError(f"a callable policy is named module:function, got {spec!r}")
    module_name, _, attr = spec.partition(":")
    try:
        obj = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"cannot import {module_name!r} for policy {spec!r}: {exc}") from exc
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"policy {spec!r}: {module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise ValueError(f"policy {spec!r} is a {type(obj).__name__}, not a callable")
    fn = obj

    def act(obs: np.ndarray, deterministic: bool) -> np.ndarray:
        return fn(obs)

    origin = getattr(inspect.getmodule(fn), "__file__", None)
    info = {"source": spec, "module_file": None if origin is None else str(origin)}
    return act, info


def write_policy_episodes(
    policy,
    env_id: str,
    output,
    *,
    policy_kind: str = "auto",
    vec_normalize=None,
    episodes: int = 50,
    seed: int = 12345,
    num_envs: int = 8,
) -> dict:
    """Roll out a policy's deterministic test episodes and write them as an ``.npz``.

    The episodes start from the initial states of ``evaluate``'s test episodes with the
    same ``seed`` (``episode_seed(seed, 10**6)``), and are written in Minari's field
    layout (:func:`~occmatch_train.demos.save_demonstrations`: ``observations`` with
    each episode's final next-observation, ``actions`` as the policy chose them,
    ``rewards``, ``terminations``, ``truncations``, ``episode_lengths``,
    ``episode_starts``), which ``python -m occmatch score EXPERT.npz FILE`` reads (and
    ``--demos`` of the trainers). ``obs_mean`` and ``obs_std`` are those of the episodes'
    own observations (a score normalises by the expert file's). torch runs on one thread.

    Parameters
    ----------
    policy : str or path-like
        A Stable-Baselines3 ``.zip``, a TorchScript file or ``module:function``
        (:func:`load_policy`).
    env_id : str
    output : path-like
        The ``.npz`` file to write (atomically).
    policy_kind : {"auto", "sb3", "torchscript", "callable"}
    vec_normalize : path-like, optional
        SB3 ``VecNormalize`` statistics of the policy (a pickle: loading it runs code).
    episodes : int, default 50
    seed : int, default 12345
    num_envs : int, default 8

    Returns
    -------
    dict
        ``output`` (str), ``env_id``, ``episodes`` (int), ``return_mean``,
        ``return_std`` (floats, population std), ``length_mean`` (float), ``steps``
        (int, rows of ``actions``), ``terminated`` (int, episodes that ended in a
        terminal state), ``policy`` (:attr:`FilePolicy.info`).

    Raises
    ------
    FileNotFoundError, ValueError
        As :func:`load_policy`; ValueError also for invalid options.
    """
    from .config import RolloutConfig
    from .demos import Demonstrations, save_demonstrations
    from .envs import make_env_group
    from .expert_files import evaluate_policy
    from .rollout import episode_seed

    RolloutConfig(
        policy=str(policy), env_id=env_id, policy_kind=policy_kind,
        vec_normalize=None if vec_normalize is None else str(vec_normalize),
        episodes=episodes, seed=seed, num_envs=num_envs, output=str(output),
    ).validate()  # fmt: skip
    limit_threads(1)
    loaded = load_policy(policy, env_id, kind=policy_kind, vec_normalize=vec_normalize)
    envs = make_env_group(env_id, num_envs)
    t0 = time.perf_counter()
    try:
        batch = evaluate_policy(envs, loaded, None, episodes, episode_seed(seed, 10**6))
    finally:
        envs.close()
    obs = batch.obs
    metadata = {
        "env_id": env_id,
        "episodes": int(episodes),
        "seed": int(seed),
        "reset_seed": int(episode_seed(seed, 10**6)),
        "deterministic": True,
        "policy": loaded.info,
        "return_mean": float(batch.returns.mean()),
        "return_std": float(batch.returns.std()),
        "length_mean": float(batch.lengths.mean()),
        "rollout_s": time.perf_counter() - t0,
        "observation_dtype": "float32",
        "obs_stats": "the episodes' own observations",
    }
    stats = RunningNormalizer(obs.shape[1])
    stats.update(obs)
    demos = Demonstrations.from_batch(batch, stats, metadata)
    written = save_demonstrations(output, demos)
    return {
        "output": str(written),
        "env_id": env_id,
        "episodes": len(batch),
        "return_mean": metadata["return_mean"],
        "return_std": metadata["return_std"],
        "length_mean": metadata["length_mean"],
        "steps": batch.n_steps,
        "terminated": int(batch.terminated.sum()),
        "policy": loaded.info,
    }


def rollout_main(cfg) -> int:
    """The ``rollout`` command: write a policy's test episodes, print a JSON summary.

    ``cfg`` is a :class:`~occmatch_train.config.RolloutConfig`.

    Returns
    -------
    int
        0.
    """
    options = config_values(cfg, ("policy_kind", "vec_normalize", "episodes", "seed", "num_envs"))
    summary = write_policy_episodes(cfg.policy, cfg.env_id, cfg.output, **options)
    print(json.dumps(summary, indent=2))
    return 0
