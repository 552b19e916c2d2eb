"""seqpgm.rl.render and `seqpgm rl render`: skill marks and strip layout on synthetic frames
everywhere; the real off-screen path on untrained agents where a backend opens a context
(the skip is decided by opening one); the error paths."""

import json

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from seqpgm.cli import app, main
from seqpgm.errors import DataError, DependencyError, InputError
from seqpgm.rl import render
from seqpgm.rl.render import (
    frame_strip,
    mark_skills,
    open_gl_context,
    render_run,
    rollout_frames,
    skill_colours,
)

runner = CliRunner()
SIZE = {"width": 64, "height": 48}


def noise_frames(count, height=48, width=64, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (count, height, width, 3), dtype=np.uint8)


# -- marks and strips on synthetic frames ---------------------------------------------------------


def test_skill_colours_are_distinct_then_repeat():
    colours = skill_colours(12)
    assert colours.shape == (12, 3) and colours.dtype == np.uint8
    assert len({tuple(c) for c in colours[:10]}) == 10
    np.testing.assert_array_equal(colours[10:], colours[:2])
    for bad in (0, -1, True, 2.0):
        with pytest.raises(InputError, match="num_skills"):
            skill_colours(bad)


def test_mark_skills_draws_a_labelled_bar_in_the_skill_colour():
    frames = noise_frames(4)
    skills = np.array([0, 2, 2, 1])
    marked = mark_skills(frames, skills, num_skills=4, bar_height=12)
    colours = skill_colours(4)
    assert marked.shape == frames.shape and marked is not frames
    np.testing.assert_array_equal(marked[:, 12:], frames[:, 12:])  # below the bar: untouched
    np.testing.assert_array_equal(frames, noise_frames(4))  # the input is not modified
    for index, skill in enumerate(skills):
        bar = marked[index, :12].reshape(-1, 3)
        in_colour = np.all(bar == colours[skill], axis=1)
        # the bar is the skill's colour except for its label, which is there
        assert 0.5 < in_colour.mean() < 1.0
        assert set(map(tuple, bar[~in_colour])) <= {(0, 0, 0), (255, 255, 255)}
    # the same skill gives the same mark; another skill another label in another colour
    np.testing.assert_array_equal(marked[1, :12], marked[2, :12])
    label = ~np.all(marked[:, :12] == colours[skills][:, None, None], axis=-1)
    assert not np.array_equal(label[0], label[3])


def test_mark_skills_default_bar_and_palette():
    marked = mark_skills(noise_frames(2, height=120), np.array([3, 3]))
    # default bar: height // 12 = 10 rows; default palette size: max(skills) + 1
    assert np.all(marked[:, :10, -1] == skill_colours(4)[3])
    assert not np.all(marked[:, 10, -1] == skill_colours(4)[3])


def test_frames_without_skills_come_back_unmarked():
    frames = noise_frames(3)
    marked = mark_skills(frames, None)
    np.testing.assert_array_equal(marked, frames)
    assert marked is not frames


@pytest.mark.parametrize(
    ("frames", "skills", "message"),
    [
        (noise_frames(2)[..., :2], np.array([0, 1]), "RGB images"),
        (noise_frames(2).astype(np.float32), np.array([0, 1]), "uint8"),
        (noise_frames(2), np.array([0, 1, 1]), r"shape \(2,\)"),
        (noise_frames(2), np.array([0.0, 1.0]), "integers"),
        (noise_frames(2), np.array([0, 4]), r"0 … 3"),
        (noise_frames(2), np.array([-1, 0]), r"0 … 3"),
    ],
)
def test_mark_skills_refuses_bad_input(frames, skills, message):
    with pytest.raises(InputError, match=message):
        mark_skills(frames, skills, num_skills=4)


def test_frame_strip_layout_without_captions():
    frames = noise_frames(5, height=10, width=20)
    strip = frame_strip(frames, columns=2)
    # 3 rows × 2 columns of (10 + 4) × (20 + 4) tiles, plus the 4-pixel border
    assert strip.shape == (3 * 14 + 4, 2 * 24 + 4, 3)
    for index in range(5):
        row, column = divmod(index, 2)
        top, left = 4 + 14 * row, 4 + 24 * column
        np.testing.assert_array_equal(strip[top : top + 10, left : left + 20], frames[index])
    assert np.all(strip[4 + 28 :, 4 + 24 :] == 255)  # the blank sixth tile
    assert np.all(strip[:4] == 255) and np.all(strip[:, :4] == 255)
    assert frame_strip(frames).shape == (14 + 4, 5 * 24 + 4, 3)  # default: one row
    assert frame_strip(frames, columns=9).shape == frame_strip(frames).shape


def test_frame_strip_captions_go_under_each_frame():
    frames = np.full((2, 40, 60, 3), 200, dtype=np.uint8)
    plain = frame_strip(frames)
    captioned = frame_strip(frames, ["t = 0", "t = 25"])
    band = 12  # max(12, 40 // 10)
    assert captioned.shape == (plain.shape[0] + band, plain.shape[1], 3)
    for left in (4, 4 + 64):
        np.testing.assert_array_equal(captioned[4 : 4 + 40, left : left + 60], frames[0])
        caption = captioned[44 : 44 + band, left : left + 60]
        assert np.any(np.all(caption == 0, axis=-1))  # black text on white
        assert set(map(tuple, caption.reshape(-1, 3))) <= {(0, 0, 0), (255, 255, 255)}
    assert not np.array_equal(captioned[44:56, 4:64], captioned[44:56, 68:128])


def test_frame_strip_refuses_bad_input():
    with pytest.raises(InputError, match="at least one frame"):
        frame_strip(noise_frames(0))
    with pytest.raises(InputError, match="columns"):
        frame_strip(noise_frames(2), columns=0)
    with pytest.raises(InputError, match="one line per frame"):
        frame_strip(noise_frames(2), ["only one"])


# -- errors found before any rendering ------------------------------------------------------------


@pytest.mark.parametrize("name", ["episode.gif", "episode", "episode.mp4.txt"])
def test_unknown_output_suffix_is_a_clear_error(tmp_path, name, capsys):
    with pytest.raises(InputError, match=r"use \.mp4 \(a video\) or \.png"):
        render_run(tmp_path / "no-such-run", tmp_path / name)
    with pytest.raises(SystemExit) as exit_info:
        main(["rl", "render", str(tmp_path), "--out", str(tmp_path / name)])
    assert exit_info.value.code == 1
    assert "the suffix decides the format" in capsys.readouterr().err


def test_output_directory_must_exist(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        render_run(tmp_path, tmp_path / "missing" / "strip.png")
    with pytest.raises(InputError, match="is a directory"):
        (tmp_path / "dir.png").mkdir()
        render_run(tmp_path, tmp_path / "dir.png")


def test_a_run_without_a_model_is_a_clear_error(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"algo": "sa", "env": "HalfCheetah-v5"}))
    with pytest.raises(DataError, match=r"holds no final\.pt or checkpoint\.pt"):
        render_run(run, tmp_path / "strip.png")
    with pytest.raises(InputError, match="not a run directory"):
        render_run(tmp_path / "absent", tmp_path / "strip.png")


def test_bad_numbers_are_refused(tmp_path):
    with pytest.raises(InputError, match="even width and height"):
        render_run(tmp_path, tmp_path / "video.mp4", width=63)
    for option in ("every", "frames", "max_steps", "columns"):
        with pytest.raises(InputError, match=option):
            render_run(tmp_path, tmp_path / "strip.png", **{option: 0})


def test_no_backend_names_what_to_install(monkeypatch):
    real_import = render.importlib.import_module

    def no_gl(name, *args):
        if name.startswith("mujoco."):
            raise ImportError(f"no OpenGL library for {name}")
        return real_import(name, *args)

    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.setattr(render.importlib, "import_module", no_gl)
    with pytest.raises(DependencyError) as error:
        open_gl_context(8, 8)
    message = str(error.value)
    assert "egl: ImportError: no OpenGL library for mujoco.egl" in message
    assert "osmesa: ImportError: no OpenGL library for mujoco.osmesa" in message
    assert "MUJOCO_GL=egl" in message and "libegl-mesa0" in message and "libosmesa6" in message
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    with pytest.raises(DependencyError, match=r"\(osmesa: ImportError"):
        open_gl_context(8, 8)  # only the backend asked for is tried
    monkeypatch.setenv("MUJOCO_GL", "wgl")
    with pytest.raises(InputError, match="MUJOCO_GL='wgl' cannot render off-screen"):
        open_gl_context(8, 8)


# -- the real rendering path ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def gl_backend():
    """The backend this machine renders with; the tests below skip, saying why, where none
    opens a context."""
    try:
        backend, context = open_gl_context(8, 8)
    except DependencyError as exc:
        pytest.skip(f"no off-screen OpenGL here: {exc}")
    context.free()
    return backend


def saved_run(root, algo_cls, env, name):
    """A run directory holding an untrained agent as final.pt."""
    run = root / name
    run.mkdir()
    agent = algo_cls(env, seed=0)
    agent.save(run / "final.pt")
    agent.close()
    (run / "config.json").write_text(json.dumps({"algo": agent.algo_name, "env": env}))
    return run


@pytest.fixture(scope="module")
def runs(tmp_path_factory, gl_backend):
    from seqpgm.rl import PPO, SkillAction

    root = tmp_path_factory.mktemp("runs")
    return {
        "sa": saved_run(root, SkillAction, "HalfCheetah-v5", "sa"),
        "ppo": saved_run(root, PPO, "HalfCheetah-v5", "ppo"),
    }


def skills_of_a_replay(run, steps, seed):
    """The skills ``predict`` samples in the first steps of the episode, without rendering."""
    from seqpgm.rl.algos.base import OnPolicyAlgorithm
    from seqpgm.rl.envs import make_env

    agent = OnPolicyAlgorithm.load(run / "final.pt")
    agent.close()
    agent.predict_generator.manual_seed(seed)
    envs = make_env(agent.env_id, seed, 1, asynchronous=False)
    obs, _ = envs.reset(seed=seed)
    state, skills = None, []
    for _ in range(steps):
        action, state = agent.predict(obs, state, deterministic=False)
        skills.append(int(state[0]))
        obs, *_ = envs.step(action)
    envs.close()
    return np.array(skills)


def test_sa_strip_marks_the_skill_of_each_step(runs, tmp_path, gl_backend):
    out = tmp_path / "strip.png"
    # sampled skills: the untrained agent's most likely skill is the same at every step
    episode = render_run(runs["sa"], out, deterministic=False, every=3, frames=4, columns=2, **SIZE)
    assert episode.backend == gl_backend and episode.algo == "sa" and episode.num_skills == 4
    np.testing.assert_array_equal(episode.steps, [0, 3, 6, 9])
    assert episode.length == 10 and not episode.ended  # stopped at the last frame
    # frame t is marked with o_t, the skill chosen at step t (seed: the run's + 10 000)
    replayed = skills_of_a_replay(runs["sa"], 10, seed=10_000)
    np.testing.assert_array_equal(episode.skills, replayed[[0, 3, 6, 9]])
    assert len(set(replayed.tolist())) > 1  # so that a mark one step off would show
    assert episode.frames.shape == (4, 48, 64, 3) and episode.frames.std() > 10
    image = np.asarray(Image.open(out).convert("RGB"))
    np.testing.assert_array_equal(image, frame_strip(episode.marked(), episode.captions(), 2))
    colours = skill_colours(4)
    assert np.all(image[4, 4 + 60 : 4 + 64] == colours[episode.skills[0]])  # the bar, right end
    assert episode.captions()[1] == "t = 3 (0.15 s)"  # HalfCheetah steps 0.05 s


def test_rendering_is_a_function_of_the_seed(runs, gl_backend):
    # sampled skills and actions too: the seed also seeds the agent's sampling
    first = rollout_frames(runs["sa"], max_steps=11, every=5, deterministic=False, seed=7, **SIZE)
    again = rollout_frames(runs["sa"], max_steps=11, every=5, deterministic=False, seed=7, **SIZE)
    assert first.length == 11 and len(first.frames) == 3
    np.testing.assert_array_equal(first.frames, again.frames)
    np.testing.assert_array_equal(first.skills, again.skills)
    assert not np.array_equal(first.frames[0], first.frames[-1])  # the cheetah moved


def test_ppo_renders_without_marks(runs, tmp_path):
    episode = render_run(runs["ppo"], tmp_path / "ppo.png", every=2, frames=2, **SIZE)
    assert episode.skills is None and episode.num_skills is None
    np.testing.assert_array_equal(episode.marked(), episode.frames)
    image = np.asarray(Image.open(tmp_path / "ppo.png").convert("RGB"))
    np.testing.assert_array_equal(image[4 : 4 + 48, 4 : 4 + 64], episode.frames[0])


def test_mp4_holds_every_step(runs, tmp_path):
    import imageio.v3 as iio

    out = tmp_path / "episode.mp4"
    episode = render_run(runs["sa"], out, max_steps=5, **SIZE)
    assert len(episode.frames) == 5 and episode.length == 5
    video = iio.imread(out)
    assert video.shape == (5, 48, 64, 3)
    assert iio.immeta(out)["fps"] == pytest.approx(20.0)
    # lossy, but close to the marked frames
    assert np.abs(video.astype(int) - episode.marked().astype(int)).mean() < 12
    assert [p.name for p in tmp_path.iterdir()] == ["episode.mp4"]  # no temporary left


def test_camera_choice(runs, gl_backend):
    tracking = rollout_frames(runs["ppo"], max_frames=1, camera=-1, **SIZE)
    model_camera = rollout_frames(runs["ppo"], max_frames=1, **SIZE)
    assert not np.array_equal(tracking.frames, model_camera.frames)
    with pytest.raises(InputError, match="camera must be -1"):
        rollout_frames(runs["ppo"], max_frames=1, camera=5, **SIZE)


def test_a_dm_control_task_renders(tmp_path, gl_backend):
    from seqpgm.rl import SkillAction

    run = saved_run(tmp_path, SkillAction, "dmc:cartpole/balance", "dmc")
    episode = rollout_frames(run, every=10, max_frames=2, **SIZE)
    assert episode.frames.shape == (2, 48, 64, 3) and episode.frames.std() > 10
    assert episode.seconds_per_step == pytest.approx(0.01)
    assert episode.skills.shape == (2,)


def test_cli_writes_the_strip_and_says_what_it_drew(runs, tmp_path, gl_backend):
    out = tmp_path / "cli.png"
    args = ["rl", "render", str(runs["sa"]), "--out", str(out), "--frames", "2", "--every", "4"]
    result = runner.invoke(app, [*args, "--width", "64", "--height", "48"])
    assert result.exit_code == 0, result.output
    assert out.is_file()
    assert f"wrote {out}: 2 frames of 5 steps" in result.output
    assert "skills shown:" in result.output and f"drawn with {gl_backend}" in result.output
    ppo = runner.invoke(
        app, ["rl", "render", str(runs["ppo"]), "--out", str(out), "--frames", "1", "--width", "64"]
    )
    assert ppo.exit_code == 0, ppo.output
    assert "ppo has no skills to mark" in ppo.output
