"""The ``video`` command: a GIF of one deterministic test episode beside the expert's.

:func:`write_video` rolls out one episode of a policy with deterministic (mean) actions
from the initial state of ``evaluate``'s first test episode (the same ``seed``), and
the bundled expert of the environment from the same state, renders both with MuJoCo's
offscreen renderer (Gymnasium's ``render_mode="rgb_array"``, the camera following the
body that the environment's default camera names) and writes one GIF: the policy on
the left, the expert on the right, each panel labelled with its name, the step and the
return so far. An episode that ends first (a fall, or its time limit) holds its last
frame, marked with the step it ended at, until the other ends or ``episode_steps``
frames are shown. The GIF is written by Pillow (a dependency of matplotlib), so no
video encoder is needed; an MP4 can be made from it with ``ffmpeg -i video.gif
video.mp4``.

The OpenGL backend of the renderer is chosen by the environment variable ``MUJOCO_GL``:
``egl`` (a GPU or Mesa's EGL, no display needed), ``osmesa`` (Mesa's software
renderer) or ``glfw`` (a window system). Unset, it is ``glfw`` where there is a display
and ``egl`` where there is none (:func:`choose_gl_backend`). The backend is tried in a
separate process before any episode runs (:func:`check_gl_backend`), so one that
cannot render is a one-line message saying what to install or set, not a crash.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import VideoConfig

__all__ = [
    "GL_BACKENDS",
    "SHADOW_SIZE",
    "Episode",
    "RenderingUnavailable",
    "check_gl_backend",
    "choose_gl_backend",
    "compose_frames",
    "main",
    "play_episode",
    "write_gif",
    "write_video",
]

#: The values of ``MUJOCO_GL`` that Gymnasium's offscreen renderer can use.
GL_BACKENDS = ("egl", "osmesa", "glfw")

#: The side of the shadow map, in pixels (MuJoCo's default of 4096 takes most of the time
#: of a frame rendered in software, and a panel of a few hundred pixels does not show it).
SHADOW_SIZE = 1024


#: What each backend needs, for the message of a backend that cannot render.
_NEEDS = {
    "egl": "libEGL (Debian/Ubuntu: apt-get install libegl1)",
    "osmesa": "libOSMesa (Debian/Ubuntu: apt-get install libosmesa6)",
    "glfw": "a display (an X11 or Wayland session)",
}

#: Renders one frame of a tiny model with ``mujoco.Renderer``; run in a fresh process.
_PROBE = """
import mujoco
model = mujoco.MjModel.from_xml_string(
    '<mujoco><worldbody><light pos="0 0 2"/><geom type="sphere" size="0.1"/></worldbody></mujoco>'
)
data = mujoco.MjData(model)
mujoco.mj_forward(model, data)
renderer = mujoco.Renderer(model, 8, 8)
renderer.update_scene(data)
assert renderer.render().shape == (8, 8, 3)
"""


class RenderingUnavailable(ValueError):
    """No OpenGL backend can render here; the message says what to install or set."""


def choose_gl_backend(environ: Mapping[str, str] | None = None) -> str:
    """The OpenGL backend that the video is rendered with.

    Parameters
    ----------
    environ : mapping, optional
        The environment variables (default :data:`os.environ`).

    Returns
    -------
    str
        One of :data:`GL_BACKENDS`: ``MUJOCO_GL`` when it is set; else ``"egl"`` on
        Linux without a display (neither ``DISPLAY`` nor ``WAYLAND_DISPLAY``) and
        ``"glfw"`` elsewhere.

    Raises
    ------
    RenderingUnavailable
        If ``MUJOCO_GL`` is set to another value.
    """
    environ = os.environ if environ is None else environ
    value = environ.get("MUJOCO_GL", "").strip().lower()
    if value:
        if value not in GL_BACKENDS:
            raise RenderingUnavailable(
                f"MUJOCO_GL={value} is not a backend of the offscreen renderer: set "
                f"MUJOCO_GL=egl (needs {_NEEDS['egl']}) or MUJOCO_GL=osmesa (needs "
                f"{_NEEDS['osmesa']})"
            )
        return value
    headless = not (environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))
    return "egl" if sys.platform.startswith("linux") and headless else "glfw"


def _probe(backend: str, timeout: float = 120.0) -> str | None:
    """Render one frame with ``backend`` in a fresh interpreter.

    Returns
    -------
    str or None
        None if it rendered; else why not, in one line (the last line of its error).
    """
    env = {**os.environ, "MUJOCO_GL": backend}
    env.pop("PYOPENGL_PLATFORM", None)  # the backend sets the one it needs
    try:
        done = subprocess.run(
            [sys.executable, "-c", _PROBE],
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        return f"rendering one frame took more than {timeout:.0f} s"
    if done.returncode == 0:
        return None
    lines = [line.strip() for line in done.stderr.splitlines() if line.strip()]
    return lines[-1] if lines else f"the renderer exited with status {done.returncode}"


def check_gl_backend(backend: str, *, chosen: bool = False) -> None:
    """Check that MuJoCo's offscreen renderer can render with ``backend``.

    A tiny model is rendered by ``mujoco.Renderer`` in a fresh interpreter, so a
    backend whose library is missing (or that crashes) leaves this process as it was.

    Parameters
    ----------
    backend : str
        One of :data:`GL_BACKENDS`.
    chosen : bool
        Whether ``MUJOCO_GL`` was unset and ``backend`` chosen by
        :func:`choose_gl_backend` (the message then says so).

    Returns
    -------
    None

    Raises
    ------
    RenderingUnavailable
        If it cannot render; the one-line message names the reason, what the backend
        needs and the other backends to set ``MUJOCO_GL`` to.
    """
    reason = _probe(backend)
    if reason is None:
        return
    how = "MUJOCO_GL is not set, so " if chosen else ""
    others = " or ".join(f"MUJOCO_GL={b} (needs {_NEEDS[b]})" for b in GL_BACKENDS if b != backend)
    raise RenderingUnavailable(
        f"cannot render: {how}MUJOCO_GL={backend} was tried and failed ({reason}); it needs "
        f"{_NEEDS[backend]}: install that, or set {others}"
    )


@contextlib.contextmanager
def _mujoco_gl(backend: str) -> Iterator[None]:
    """``MUJOCO_GL`` set to ``backend`` inside the block (Gymnasium's renderer reads it
    when an environment renders its first frame), as it was after."""
    before = os.environ.get("MUJOCO_GL")
    os.environ["MUJOCO_GL"] = backend
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MUJOCO_GL", None)
        else:
            os.environ["MUJOCO_GL"] = before


@dataclass
class Episode:
    """One episode as :func:`play_episode` played it.

    Attributes
    ----------
    label : str
        The name shown on its panel.
    frames : list of numpy.ndarray
        ``(height, width, 3)`` uint8 each: the state before each step, then the final
        state if the episode ended (empty when not rendered).
    rewards : numpy.ndarray
        ``(steps,)`` float64, the reward of each step.
    terminated : bool
        The episode reached a terminal state (for the MuJoCo walkers, a fall).
    truncated : bool
        The episode reached the environment's time limit.
    """

    label: str
    frames: list = field(repr=False)
    rewards: np.ndarray
    terminated: bool
    truncated: bool

    @property
    def steps(self) -> int:
        """The steps played."""
        return len(self.rewards)

    @property
    def ended(self) -> bool:
        """Whether the episode ended (terminated or truncated) within the steps played."""
        return self.terminated or self.truncated


def play_episode(
    env,
    policy,
    normalizer,
    *,
    steps: int,
    reset_seed: int,
    label: str = "",
    render: bool = True,
) -> Episode:
    """Play one episode with deterministic actions, rendering a frame before each step.

    The policy acts as in :func:`~occmatch_train.rollout.collect_episodes` (the same
    actor, float32 actions clipped to the action space), so from the same reset seed
    the episode is that of the rollout, step for step.

    Parameters
    ----------
    env : gymnasium.Env
        The environment, with ``render_mode="rgb_array"`` when ``render``.
    policy : GaussianPolicy or FilePolicy
        A policy of ours (acting on observations normalised by ``normalizer``) or of
        another library (:func:`~occmatch_train.policy_files.load_policy`, with
        ``normalizer`` None).
    normalizer : RunningNormalizer or None
    steps : int
        The most steps played.
    reset_seed : int
        The seed of the reset.
    label : str
        The panel's name.
    render : bool
        Render frames (False: the episode only, ``frames`` empty).

    Returns
    -------
    Episode
        ``min(steps, episode length)`` steps; ``frames`` holds one frame per step, and
        the final state's frame when the episode ended.
    """
    import torch

    from .rollout import make_actor

    actor = make_actor(policy, True, torch.Generator().manual_seed(0))
    low = np.asarray(env.action_space.low, dtype=np.float64)
    high = np.asarray(env.action_space.high, dtype=np.float64)
    obs, _ = env.reset(seed=int(reset_seed))
    frame = _frame_renderer(env) if render else None
    frames, rewards = [], []
    terminated = truncated = False
    while len(rewards) < steps and not (terminated or truncated):
        if frame is not None:
            frames.append(frame())
        x = np.asarray(obs, dtype=np.float64)[None]
        act = actor(x.copy() if normalizer is None else normalizer.normalize(x))
        act = np.asarray(act, dtype=np.float32).reshape(-1).astype(np.float64)
        obs, reward, terminated, truncated, _ = env.step(np.clip(act, low, high))
        rewards.append(float(reward))
    if frame is not None and (terminated or truncated):
        frames.append(frame())
    return Episode(label, frames, np.asarray(rewards), bool(terminated), bool(truncated))


def _frame_renderer(env) -> Callable[[], np.ndarray]:
    """A function that renders the current state of ``env`` as a frame, the camera
    following the robot.

    Gymnasium's MuJoCo environments name the body their default camera follows
    (``trackbodyid``) but render through a free camera that stays where the episode
    started, so a walker soon leaves the picture. Here, before each frame, the
    camera's look-at point moves over that body's centre of mass (horizontally: its
    height, distance, azimuth and elevation stay the environment's). The shadow map is
    :data:`SHADOW_SIZE` pixels at most. Call it after the reset.

    Returns
    -------
    callable
        ``render()`` returning the frame ``(height, width, 3)`` uint8.
    """
    base = env.unwrapped
    quality = base.model.vis.quality
    quality.shadowsize = min(int(quality.shadowsize), SHADOW_SIZE)
    try:
        env.render()  # the viewer, with the environment's default camera settings
    except Exception as exc:  # the backend's own error, after the probe rendered
        name = getattr(getattr(env, "spec", None), "id", None) or "the environment"
        last = [line for line in str(exc).splitlines() if line.strip()] or [type(exc).__name__]
        raise RenderingUnavailable(
            f"cannot render {name} with MUJOCO_GL={os.environ.get('MUJOCO_GL', '')}: "
            f"{last[-1].strip()}"
        ) from exc
    renderer = getattr(base, "mujoco_renderer", None)
    config = getattr(renderer, "default_cam_config", None) or {}
    body = config.get("trackbodyid")
    cam = None
    if body is not None and int(body) >= 0 and getattr(renderer, "camera_id", None) == -1:
        cam = renderer.viewer.cam

    def render() -> np.ndarray:
        if cam is not None:
            cam.lookat[:2] = base.data.subtree_com[int(body)][:2]
        return np.asarray(env.render(), dtype=np.uint8)

    return render


def compose_frames(episodes: list[Episode], frames: int) -> Iterator[np.ndarray]:
    """The frames of the video: the episodes' panels side by side, labelled.

    Frame ``t`` shows each episode's state before step ``t``; an episode that ended
    holds its final frame. Each panel is labelled at the top with its name and at the
    bottom with the step and the return so far (or the step it ended at, and why).

    Parameters
    ----------
    episodes : list of Episode
        Rendered, all of one frame size ``(height, width, 3)``.
    frames : int
        The number of frames.

    Returns
    -------
    iterator of numpy.ndarray
        ``frames`` arrays ``(height, n * width + 4 * (n - 1), 3)`` uint8 (panels
        ``n = len(episodes)``, 4-pixel gaps between them).
    """
    from PIL import Image, ImageDraw, ImageFont

    height, width = episodes[0].frames[0].shape[:2]
    gap = 4
    size = max(8, height // 18)
    try:
        font = ImageFont.load_default(size=size)
    except TypeError:  # Pillow before 10.1: one bitmap size
        font = ImageFont.load_default()
    returns = [np.concatenate([[0.0], np.cumsum(e.rewards)]) for e in episodes]
    for t in range(frames):
        canvas = Image.new("RGB", (len(episodes) * (width + gap) - gap, height), (40, 40, 40))
        draw = ImageDraw.Draw(canvas)
        for k, (e, ret) in enumerate(zip(episodes, returns, strict=True)):
            x = k * (width + gap)
            i = min(t, len(e.frames) - 1)
            canvas.paste(Image.fromarray(e.frames[i]), (x, 0))
            if e.ended and t >= e.steps:
                why = "fell" if e.terminated else "time limit"
                status = f"ended at step {e.steps} ({why}), return {ret[-1]:.0f}"
            else:
                status = f"step {t}, return {ret[min(t, e.steps)]:.0f}"
            for text, y in ((e.label, 2), (status, height - size - 4)):
                box = draw.textbbox((x + 3, y), text, font=font)
                draw.rectangle((box[0] - 2, box[1] - 1, box[2] + 2, box[3] + 1), fill=(0, 0, 0))
                draw.text((x + 3, y), text, fill=(255, 255, 255), font=font)
        yield np.asarray(canvas)


def write_gif(path, frames, fps: int) -> int:
    """Write frames as a looping GIF with Pillow, atomically.

    Parameters
    ----------
    path : path-like
        The ``.gif`` file.
    frames : iterable of numpy.ndarray
        ``(height, width, 3)`` uint8 each, all of one size.
    fps : int
        Frames per second (GIF delays are whole hundredths of a second, so it plays at
        ``100 / round(100 / fps)``).

    Returns
    -------
    int
        The number of frames written.

    Raises
    ------
    ValueError
        If there is no frame.
    """
    from PIL import Image

    from .checkpoint import atomic_write_bytes

    # One palette for every frame, the first frame's 256 colours, without dithering: the
    # pixels that do not change between frames keep their colour index, so the GIF holds
    # only what changed (frames each on its own palette, or dithered, take a third more
    # room, and longer to make).
    images, palette = [], None
    for f in frames:
        image = Image.fromarray(np.asarray(f, dtype=np.uint8))
        if palette is None:
            palette = image.quantize(256)
        images.append(image.quantize(palette=palette, dither=Image.Dither.NONE))
    if not images:
        raise ValueError("no frame to write")
    buffer = io.BytesIO()
    images[0].save(
        buffer,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=10 * max(2, round(100 / fps)),
        loop=0,
    )
    atomic_write_bytes(Path(path), buffer.getvalue())
    return len(images)


def _default_output(cfg: VideoConfig, kind: str | None) -> Path:
    """Where the video goes without ``--output``."""
    if cfg.policy:
        if kind == "callable":
            return Path(cfg.policy.replace(":", ".") + ".video.gif")
        return Path(cfg.policy).with_name(Path(cfg.policy).stem + ".video.gif")
    path = Path(cfg.run_dir)
    return path / "video.gif" if path.is_dir() else path.with_name(path.stem + ".video.gif")


def write_video(cfg: VideoConfig, log: Callable[[str], None] | None = None) -> dict:
    """Render the episodes of ``cfg`` and write the GIF.

    Parameters
    ----------
    cfg : VideoConfig
        A run (``run_dir``: its ``policy.pt``, else its ``checkpoint.pt``; an expert
        directory or file) or a policy of another library (``policy``, ``env_id``).
    log : callable, optional
        Called with a line saying what starts (each episode, the writing) and that no
        expert is bundled, where none is (default: nothing is said).

    Returns
    -------
    dict
        JSON-ready: ``output`` (str), ``frames``, ``width`` and ``height`` (of the GIF,
        ints), ``fps``, ``gl_backend`` (str), ``env_id``, ``reset_seed`` (int), and
        ``episodes``: one dict per panel, left to right, with ``label``, ``steps``
        (int), ``return`` (float, of the steps played), ``terminated`` and ``truncated``
        (bools), and ``source`` (the policy file, or ``"bundled expert"``).

    Raises
    ------
    RenderingUnavailable
        If no OpenGL backend renders here (checked once the policies are loaded,
        before any episode runs).
    FileNotFoundError, ValueError
        A missing or unreadable policy, or invalid options.
    """
    cfg.validate()
    backend = choose_gl_backend()

    from .envs import make_env
    from .expert_files import bundled_expert_dir, load_expert
    from .rollout import episode_seed
    from .run_state import policy_file
    from .threads import limit_threads

    say = log if log is not None else (lambda line: None)
    limit_threads(1)
    shown = []  # (label, source, policy, normalizer)
    kind = None
    if cfg.policy:
        from .policy_files import load_policy

        env_id = cfg.env_id
        loaded = load_policy(
            cfg.policy, env_id, kind=cfg.policy_kind, vec_normalize=cfg.vec_normalize
        )
        kind = loaded.kind
        shown.append((Path(cfg.policy).name, str(cfg.policy), loaded, None))
    else:
        path = Path(cfg.run_dir)
        policy_path = policy_file(path)
        learner = load_expert(policy_path)
        env_id = learner.env_id
        label = path.resolve().name if path.is_dir() else path.name
        shown.append((label, str(policy_path), learner.policy, learner.normalizer))
    if cfg.expert:
        try:
            expert = load_expert(bundled_expert_dir(env_id))
        except ValueError:
            say(f"no bundled expert for {env_id}: the video shows the policy alone")
        else:
            shown.append(("expert", "bundled expert", expert.policy, expert.normalizer))
    output = Path(cfg.output) if cfg.output is not None else _default_output(cfg, kind)
    if output.is_dir() or not output.parent.is_dir():  # refused before any rendering
        what = "is a directory" if output.is_dir() else f"has no directory {output.parent}"
        raise ValueError(f"output {str(output)!r} {what}")
    check_gl_backend(backend, chosen=not os.environ.get("MUJOCO_GL", "").strip())
    # the initial state of evaluate's first test episode with the same seed
    reset_seed = episode_seed(episode_seed(cfg.seed, 10**6), 0)
    episodes = []
    with _mujoco_gl(backend):
        for label, _, policy, normalizer in shown:
            say(f"rendering {label}: one episode, at most {cfg.episode_steps} steps ({backend})")
            env = make_env(env_id, render_mode="rgb_array", width=cfg.width, height=cfg.height)
            try:
                episodes.append(
                    play_episode(
                        env, policy, normalizer, steps=cfg.episode_steps, reset_seed=reset_seed,
                        label=label,
                    )
                )  # fmt: skip
            finally:
                env.close()
    frames = min(cfg.episode_steps, max(len(e.frames) for e in episodes))
    say(f"writing {output} ({frames} frames)")
    written = write_gif(output, compose_frames(episodes, frames), cfg.fps)
    height, width = episodes[0].frames[0].shape[:2]
    return {
        "output": str(output),
        "frames": written,
        "width": len(episodes) * (width + 4) - 4,
        "height": height,
        "fps": cfg.fps,
        "gl_backend": backend,
        "env_id": env_id,
        "reset_seed": int(reset_seed),
        "episodes": [
            {
                "label": e.label,
                "source": source,
                "steps": e.steps,
                "return": float(e.rewards.sum()),
                "terminated": e.terminated,
                "truncated": e.truncated,
            }
            for e, (_, source, _, _) in zip(episodes, shown, strict=True)
        ],
    }


def main(cfg: VideoConfig) -> int:
    """The ``video`` command: write the GIF, print a JSON summary.

    Parameters
    ----------
    cfg : VideoConfig

    Returns
    -------
    int
        0. A backend that cannot render raises :class:`RenderingUnavailable` (a
        ValueError: the command line prints its one line and exits with status 2).
    """
    summary = write_video(cfg, log=lambda line: print(line, file=sys.stderr, flush=True))
    print(json.dumps(summary, indent=2))
    return 0
