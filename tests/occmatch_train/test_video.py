"""The video command: a GIF of a test episode beside the bundled expert's."""

import json
import shutil
import sys

import numpy as np
import pytest
from PIL import Image

from occmatch_train import video
from occmatch_train.__main__ import main
from occmatch_train.cli import make_config
from occmatch_train.config import DATA_DIR, VideoConfig

HOPPER = DATA_DIR / "hopper-v5"
#: A tiny video: three frames of 64 x 48 pixels per panel.
TINY = ["--episode-steps", "3", "--width", "64", "--height", "48", "--fps", "10"]


def _one_line_error(capsys, code, *needles):
    out = capsys.readouterr()
    assert code == 2, out.err
    assert out.err.count("\n") == 1 and "Traceback" not in out.err, out.err
    assert out.err.startswith("python -m occmatch_train video: error: "), out.err
    for needle in needles:
        assert needle in out.err, out.err
    return out.err


@pytest.fixture(scope="module")
def rendering():
    """The backend this machine renders with; the tests that render skip, saying why,
    where none can."""
    backend = video.choose_gl_backend()
    reason = video._probe(backend)
    if reason is not None:
        pytest.skip(f"no OpenGL backend renders here (MUJOCO_GL={backend}: {reason})")
    return backend


@pytest.mark.slow  # a rendering process, then two environments rendered: a few seconds
def test_a_tiny_video_of_the_bundled_hopper_expert(rendering, tmp_path, capsys):
    run = tmp_path / "hopper-run"
    run.mkdir()
    shutil.copy(HOPPER / "policy.pt", run / "policy.pt")  # a run directory holds its policy
    code = main(["video", str(run), *TINY])
    out = capsys.readouterr()
    assert code == 0, out.err
    summary = json.loads(out.out)
    gif = run / "video.gif"  # the default output: beside the run
    assert summary["output"] == str(gif) and summary["gl_backend"] == rendering
    assert [e["label"] for e in summary["episodes"]] == ["hopper-run", "expert"]
    # the same policy from the same initial state: the same episode on both sides
    assert [e["steps"] for e in summary["episodes"]] == [3, 3]
    assert summary["episodes"][0]["return"] == summary["episodes"][1]["return"]
    with Image.open(gif) as image:
        assert image.format == "GIF" and image.n_frames == summary["frames"] == 3
        assert image.size == (summary["width"], summary["height"]) == (2 * 64 + 4, 48)
        assert image.info["duration"] == 100  # 10 frames per second
        image.seek(2)
        frame = np.asarray(image.convert("RGB"))
    assert frame.std() > 10  # a picture, not a blank
    assert "rendering hopper-run" in out.err and "rendering expert" in out.err


def test_a_missing_backend_is_one_line_naming_what_to_install(monkeypatch, tmp_path, capsys):
    # the failure of a machine without libEGL, simulated: the probe reports it
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    tried = []
    monkeypatch.setattr(
        video,
        "_probe",
        lambda backend: tried.append(backend) or "ImportError: Unable to load EGL library",
    )
    monkeypatch.setattr(video, "play_episode", lambda *a, **k: pytest.fail("an episode ran"))
    gif = tmp_path / "x.gif"
    code = main(["video", str(HOPPER), "--output", str(gif), *TINY])
    if sys.platform.startswith("linux"):
        assert tried == ["egl"]
        _one_line_error(
            capsys, code, "MUJOCO_GL is not set, so MUJOCO_GL=egl was tried",
            "Unable to load EGL library", "libEGL", "MUJOCO_GL=osmesa", "libosmesa6",
        )  # fmt: skip
    else:
        assert tried == ["glfw"]
        _one_line_error(capsys, code, "MUJOCO_GL=glfw was tried", "MUJOCO_GL=egl")
    assert not gif.exists()
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    code = main(["video", str(HOPPER), "--output", str(gif), *TINY])
    err = _one_line_error(capsys, code, "MUJOCO_GL=osmesa was tried", "MUJOCO_GL=egl (needs")
    assert "not set" not in err and tried[-1] == "osmesa"


def test_an_unknown_mujoco_gl_is_refused_before_mujoco_is_asked(monkeypatch, capsys):
    monkeypatch.setenv("MUJOCO_GL", "opengl")
    monkeypatch.setattr(video, "_probe", lambda backend: pytest.fail("probed"))
    code = main(["video", str(HOPPER), *TINY])
    _one_line_error(capsys, code, "MUJOCO_GL=opengl is not a backend", "MUJOCO_GL=egl")


def test_the_backend_is_mujoco_gl_else_egl_without_a_display():
    assert video.choose_gl_backend({"MUJOCO_GL": " OSMesa "}) == "osmesa"
    headless = video.choose_gl_backend({})
    desktop = video.choose_gl_backend({"DISPLAY": ":0"})
    assert desktop == "glfw"
    assert headless == ("egl" if sys.platform.startswith("linux") else "glfw")
    with pytest.raises(video.RenderingUnavailable, match="MUJOCO_GL=egl"):
        video.choose_gl_backend({"MUJOCO_GL": "wgl"})


def test_the_episode_is_evaluates_first_test_episode():
    # the same reset seed, the same actor and the same clipping as the rollout of evaluate
    from occmatch_train.envs import make_env, make_env_group
    from occmatch_train.expert_files import load_expert
    from occmatch_train.rollout import collect_episodes, episode_seed

    expert = load_expert(HOPPER)
    seed = episode_seed(12345, 10**6)
    envs = make_env_group("Hopper-v5", 1)
    try:
        batch = collect_episodes(
            envs, expert.policy, expert.normalizer, episodes=1, seed=seed, deterministic=True,
            update_normalizer=False, max_episode_steps=20,
        )  # fmt: skip
    finally:
        envs.close()
    env = make_env("Hopper-v5")
    try:
        played = video.play_episode(
            env, expert.policy, expert.normalizer, steps=20, reset_seed=episode_seed(seed, 0),
            render=False,
        )  # fmt: skip
    finally:
        env.close()
    assert played.frames == [] and played.steps == 20 and not played.ended
    np.testing.assert_array_equal(played.rewards, batch.episodes[0].rewards)


def test_frames_side_by_side_and_a_gif_of_them(tmp_path):
    # no rendering: two episodes of solid frames, the first ending (a fall) after 2 steps
    def episode(label, colour, steps, terminated):
        frames = [np.full((40, 50, 3), colour + i, np.uint8) for i in range(steps + terminated)]
        return video.Episode(label, frames, np.ones(steps), terminated, False)

    fell, walked = episode("learner", 60, 2, True), episode("expert", 160, 5, False)
    frames = list(video.compose_frames([fell, walked], 5))
    assert len(frames) == 5 and all(f.shape == (40, 2 * 50 + 4, 3) for f in frames)
    # the learner's panel holds its final frame (index 2) from step 2 on
    assert frames[4][20, 25].tolist() == [62, 62, 62] == frames[2][20, 25].tolist()
    assert frames[1][20, 25].tolist() == [61, 61, 61]
    assert frames[4][20, 54 + 25].tolist() == [164, 164, 164]
    gif = tmp_path / "x.gif"
    assert video.write_gif(gif, frames, fps=25) == 5
    with Image.open(gif) as image:
        assert image.n_frames == 5 and image.size == (104, 40) and image.info["duration"] == 40
    with pytest.raises(ValueError, match="no frame"):
        video.write_gif(tmp_path / "y.gif", [], fps=25)


@pytest.mark.parametrize(
    ("options", "needle"),
    [
        ({}, "run_dir is required"),
        ({"run_dir": "runs/x", "policy": "p.zip", "env_id": "Hopper-v5"}, "not both"),
        ({"policy": "p.zip"}, "env_id is required"),
        ({"run_dir": "runs/x", "env_id": "Hopper-v5"}, "goes with --policy"),
        ({"run_dir": "runs/x", "output": "x.mp4"}, "ffmpeg -i video.gif video.mp4"),
        ({"run_dir": "runs/x", "fps": 60}, "fps=60"),
        ({"run_dir": "runs/x", "episode_steps": 0}, "episode_steps=0"),
        ({"run_dir": "runs/x", "width": 8}, "width=8"),
    ],
)
def test_invalid_options_are_refused(options, needle):
    with pytest.raises(ValueError) as info:
        make_config(VideoConfig, **options)
    assert needle in str(info.value)


def test_a_missing_run_or_output_directory_is_one_line(monkeypatch, tmp_path, capsys):
    # both refused before the backend is tried
    monkeypatch.setattr(video, "_probe", lambda backend: pytest.fail("probed"))
    code = main(["video", str(tmp_path / "nothing"), *TINY])
    _one_line_error(capsys, code, "nothing")
    code = main(["video", str(HOPPER), "--output", str(tmp_path / "no" / "x.gif"), *TINY])
    _one_line_error(capsys, code, "has no directory")


def test_a_backend_whose_library_is_missing_fails_in_the_probe_not_here():
    # osmesa without libOSMesa, for real where it is missing: the probe's process fails
    reason = video._probe("osmesa")
    if reason is None:
        pytest.skip("MUJOCO_GL=osmesa renders here: no missing library to detect")
    assert "\n" not in reason and reason
    with pytest.raises(video.RenderingUnavailable) as info:
        video.check_gl_backend("osmesa")
    message = str(info.value)
    assert "\n" not in message and "libOSMesa" in message and "MUJOCO_GL=egl" in message


@pytest.mark.slow  # a rendering process and two environments rendered: a few seconds
def test_a_policy_of_another_library_beside_the_expert(rendering, tmp_path, monkeypatch, capsys):
    (tmp_path / "video_policies.py").write_text(
        "import numpy as np\n\n\ndef still(obs):\n    return np.zeros((len(obs), 3))\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, "video_policies", raising=False)
    args = ["video", "--policy", "video_policies:still", "--env", "Hopper-v5", *TINY]
    code = main([*args, "--episode-steps", "40"])
    out = capsys.readouterr()
    assert code == 0, out.err
    summary = json.loads(out.out)
    # the default output of a module:function, in the working directory
    assert summary["output"] == "video_policies.still.video.gif"
    assert [e["source"] for e in summary["episodes"]] == ["video_policies:still", "bundled expert"]
    still, expert = summary["episodes"]
    assert still["steps"] <= 40 and expert["steps"] == 40 and not expert["terminated"]
    with Image.open(tmp_path / summary["output"]) as image:
        assert image.n_frames == summary["frames"] == 40
    code = main([*args, "--no-expert", "--output", str(tmp_path / "alone.gif")])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and len(summary["episodes"]) == 1 and summary["width"] == 64
