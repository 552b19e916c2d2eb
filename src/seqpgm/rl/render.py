"""A video or frame strip of one episode of a trained run, the active skill marked on each frame.

The thesis reads SA's skills off the agent's behaviour (§3.1.2-3.1.3: one skill runs, another
recovers); this module shows that behaviour. :func:`rollout_frames` loads a run's agent (its
``final.pt``, else ``checkpoint.pt``), plays one episode of its task and draws the MuJoCo scene
at the chosen steps through an off-screen OpenGL context; :func:`mark_skills` puts a bar in the
skill's colour with its label (``skill 2``, the index of ``skills.csv``) on top of each frame;
:func:`frame_strip` lays frames out as a captioned grid; :func:`render_run` does all of it and
writes an MP4 or a PNG strip. Agents without skills (PPO) are drawn without marks.

Frame ``t`` shows the state s_t the agent acts on at step t and is marked with the skill o_t
it chose there, the same (t, skill) pair a row of ``skills.csv`` holds.

Off-screen rendering
--------------------
MuJoCo draws through EGL or OSMesa (:data:`GL_BACKENDS`). ``MUJOCO_GL`` chooses one; when it
is unset, EGL is tried first (it also runs on Mesa's software rasteriser, without a GPU),
then OSMesa. A backend that cannot open a context raises a :class:`DependencyError` naming
what was tried, why each failed, and the variable and Debian packages that would fix it.
PyOpenGL fixes its platform at its first import in a process, so only the first backend
tried in a process can succeed when ``PYOPENGL_PLATFORM`` was not set beforehand.
"""

from __future__ import annotations

import functools
import importlib
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from seqpgm.errors import DependencyError, InputError

if TYPE_CHECKING:
    import mujoco
    from gymnasium.vector import VectorEnv

    from seqpgm.rl.algos.base import OnPolicyAlgorithm

__all__ = [
    "GL_BACKENDS",
    "OUTPUT_SUFFIXES",
    "RenderedEpisode",
    "check_output",
    "frame_strip",
    "mark_skills",
    "open_gl_context",
    "render_run",
    "rollout_frames",
    "skill_colours",
    "write_mp4",
    "write_png",
]

GL_BACKENDS = ("egl", "osmesa")
"""The off-screen OpenGL backends tried, in this order, when ``MUJOCO_GL`` is unset."""

OUTPUT_SUFFIXES = (".mp4", ".png")
"""What :func:`render_run` writes: a video, or a strip of frames."""

DEFAULT_STRIP_EVERY = 25
"""Steps between the frames of a PNG strip (1.25 s of HalfCheetah, whose step is 0.05 s)."""
DEFAULT_STRIP_FRAMES = 8

# matplotlib's "tab10": skill k has the colour of line k in the thesis-style plots
_PALETTE = np.array(
    [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
        (188, 189, 34),
        (23, 190, 207),
    ],
    dtype=np.uint8,
)
_SEED_OFFSET = 10_000  # the seeds of `seqpgm rl eval`: a render shows its first episode
_MARGIN = 4  # pixels between tiles of a strip, and left of a label


# --------------------------------------------------------------------------------------------
# Marking frames and laying out strips (pure numpy)
# --------------------------------------------------------------------------------------------


def skill_colours(num_skills: int) -> NDArray[np.uint8]:
    """The colour of each skill, shape (num_skills, 3), RGB ``uint8`` (tab10, repeating)."""
    if isinstance(num_skills, bool) or not isinstance(num_skills, int | np.integer):
        raise InputError(f"num_skills must be a positive integer, got {num_skills!r}")
    if num_skills < 1:
        raise InputError(f"num_skills must be a positive integer, got {num_skills!r}")
    return _PALETTE[np.arange(num_skills) % len(_PALETTE)]


def _check_frames(frames: Any) -> NDArray[np.uint8]:
    array = np.asarray(frames)
    if array.ndim != 4 or array.shape[-1] != 3 or array.dtype != np.uint8:
        raise InputError(
            "frames must be RGB images, a uint8 array of shape (n, height, width, 3), got "
            f"{array.dtype} of shape {array.shape}"
        )
    return array


@functools.lru_cache(maxsize=128)
def _text_mask(text: str, height: int) -> NDArray[np.bool_]:
    """The pixels of ``text`` drawn in Pillow's bundled font, shape (height, text width)."""
    from PIL import Image, ImageDraw, ImageFont

    font = ImageFont.load_default(size=max(6, round(height * 0.8)))
    left, top, right, bottom = font.getbbox(text)
    image = Image.new("L", (right - left, height))
    offset = ((height - (bottom - top)) // 2) - top
    ImageDraw.Draw(image).text((-left, offset), text, fill=255, font=font)
    return np.asarray(image) > 127


def _stamp(images: NDArray[np.uint8], text: str, rows: slice, ink: NDArray[np.uint8]) -> None:
    """Write ``text`` in colour ``ink`` into rows ``rows`` of every image (in place), from
    the left margin, clipped at the right edge."""
    height = rows.stop - rows.start
    mask = _text_mask(text, height)[:, : max(0, images.shape[2] - _MARGIN)]
    columns = slice(_MARGIN, _MARGIN + mask.shape[1])
    images[:, rows, columns][:, mask] = ink


def mark_skills(
    frames: NDArray[np.uint8],
    skills: NDArray[np.integer] | None,
    num_skills: int | None = None,
    bar_height: int | None = None,
) -> NDArray[np.uint8]:
    """Frames with the active skill marked: a bar in the skill's colour across the top,
    labelled ``skill k``.

    Parameters
    ----------
    frames : ndarray of uint8, shape (n, height, width, 3)
    skills : ndarray of int, shape (n,), or None
        The skill active at each frame (0 … num_skills − 1); None for an agent without skills,
        whose frames come back unmarked.
    num_skills : int, optional
        How many skills the agent has (the palette's size); default ``max(skills) + 1``.
    bar_height : int, optional
        In pixels; default ``max(10, height // 12)``, at most the frame's height.

    Returns
    -------
    ndarray of uint8, shape (n, height, width, 3)
        A new array; ``frames`` is not modified.
    """
    frames = _check_frames(frames)
    marked = frames.copy()
    if skills is None:
        return marked
    skills = np.asarray(skills)
    if skills.shape != (frames.shape[0],) or not np.issubdtype(skills.dtype, np.integer):
        raise InputError(
            f"skills must be integers of shape ({frames.shape[0]},), one per frame, got "
            f"{skills.dtype} of shape {skills.shape}"
        )
    if num_skills is None:
        num_skills = int(skills.max(initial=0)) + 1
    if skills.size and (skills.min() < 0 or skills.max() >= num_skills):
        raise InputError(
            f"skills must lie in 0 … {num_skills - 1}, got values from {skills.min()} to "
            f"{skills.max()}"
        )
    height = frames.shape[1]
    bar = min(height, max(10, height // 12) if bar_height is None else int(bar_height))
    if bar < 1:
        raise InputError(f"bar_height must be a positive number of pixels, got {bar_height!r}")
    colours = skill_colours(num_skills)
    marked[:, :bar] = colours[skills][:, None, None, :]
    for skill in np.unique(skills):
        at = np.flatnonzero(skills == skill)
        # dark ink on light colours, white on dark ones (ITU-R BT.601 luma)
        luma = colours[skill].astype(float) @ np.array([0.299, 0.587, 0.114])
        ink = np.full(3, 0 if luma > 150 else 255, dtype=np.uint8)
        bars = marked[at, :bar]
        _stamp(bars, f"skill {skill}", slice(0, bar), ink)
        marked[at, :bar] = bars
    return marked


def frame_strip(
    frames: NDArray[np.uint8],
    captions: Sequence[str] | None = None,
    columns: int | None = None,
) -> NDArray[np.uint8]:
    """Frames tiled into one image, left to right then top to bottom, on a white ground.

    Parameters
    ----------
    frames : ndarray of uint8, shape (n, height, width, 3), n ≥ 1
    captions : sequence of str, optional
        One line under each frame (e.g. ``"t = 50 (2.50 s)"``).
    columns : int, optional
        Frames per row; default all of them in one row.

    Returns
    -------
    ndarray of uint8, shape (rows · (height + caption + 4) + 4, columns · (width + 4) + 4, 3)
        ``rows = ceil(n / columns)``; the caption band is ``max(12, height // 10)`` pixels high
        when captions are given, else 0; 4-pixel white gaps around every tile.
    """
    frames = _check_frames(frames)
    count, height, width, _ = frames.shape
    if count == 0:
        raise InputError("frame_strip needs at least one frame")
    columns = count if columns is None else columns
    if isinstance(columns, bool) or not isinstance(columns, int) or columns < 1:
        raise InputError(f"columns must be a positive integer, got {columns!r}")
    columns = min(columns, count)
    if captions is not None and len(captions) != count:
        raise InputError(f"captions must hold one line per frame ({count}), got {len(captions)}")
    caption = 0 if captions is None else max(12, height // 10)
    rows = -(-count // columns)
    # each tile: the frame, its caption band below, a gap right and below; blank tiles pad
    # the last row
    tiles = np.full(
        (rows * columns, height + caption + _MARGIN, width + _MARGIN, 3), 255, dtype=np.uint8
    )
    tiles[:count, :height, :width] = frames
    if captions is not None:
        black = np.zeros(3, dtype=np.uint8)
        for index, text in enumerate(captions):
            _stamp(
                tiles[index : index + 1, :, :width], text, slice(height, height + caption), black
            )
    grid = tiles.reshape(rows, columns, *tiles.shape[1:]).transpose(0, 2, 1, 3, 4)
    grid = grid.reshape(rows * tiles.shape[1], columns * tiles.shape[2], 3)
    strip = np.full((grid.shape[0] + _MARGIN, grid.shape[1] + _MARGIN, 3), 255, dtype=np.uint8)
    strip[_MARGIN:, _MARGIN:] = grid
    return strip


# --------------------------------------------------------------------------------------------
# Off-screen rendering of a MuJoCo scene
# --------------------------------------------------------------------------------------------

_BACKEND_HELP = (
    "install the libraries of one backend — EGL (Debian: libegl1 libegl-mesa0, or a GPU "
    "driver's EGL) or OSMesa (Debian: libosmesa6) — and choose it with MUJOCO_GL=egl or "
    "MUJOCO_GL=osmesa (PYOPENGL_PLATFORM, if set, must name the same one)"
)


def open_gl_context(width: int, height: int) -> tuple[str, Any]:
    """An off-screen OpenGL context for MuJoCo, made current.

    Tries ``MUJOCO_GL`` if it is set, else ``PYOPENGL_PLATFORM`` if it names one of
    :data:`GL_BACKENDS`, else each of them in turn, by actually creating a context.

    Returns
    -------
    backend : str
        ``"egl"`` or ``"osmesa"`` (or ``"glfw"`` when ``MUJOCO_GL`` asks for it).
    context : mujoco's ``GLContext`` of that backend; call ``free()`` when done.

    Raises
    ------
    InputError
        ``MUJOCO_GL`` names no off-screen backend.
    DependencyError
        No backend could create a context; the message lists each one's error and what to
        install.
    """
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    platform = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if requested:
        if requested not in (*GL_BACKENDS, "glfw"):
            raise InputError(
                f"MUJOCO_GL={requested!r} cannot render off-screen; set it to egl or osmesa "
                "(or glfw, with a display), or unset it to try egl, then osmesa"
            )
        candidates: tuple[str, ...] = (requested,)
    elif platform in GL_BACKENDS:
        candidates = (platform,)
    else:
        candidates = GL_BACKENDS
    failures = []
    for backend in candidates:
        try:
            context = importlib.import_module(f"mujoco.{backend}").GLContext(width, height)
            context.make_current()
        # a backend fails in many ways (ImportError, OSError, PyOpenGL's errors, RuntimeError
        # from the driver); each is reported below with the backend it came from
        except Exception as exc:
            first_line = (str(exc).strip().splitlines() or [""])[0][:300]
            failures.append(f"{backend}: {type(exc).__name__}: {first_line}")
            continue
        return backend, context
    tried = "; ".join(failures)
    raise DependencyError(
        f"MuJoCo off-screen rendering is not available ({tried}); to fix it, {_BACKEND_HELP}"
    )


class _OffscreenRenderer:
    """RGB images of a MuJoCo model's current state (``data``), drawn off-screen.

    ``camera`` is a camera of the model (by index) or −1: a free camera tracking body 1 (the
    root of a walker). By default the model's first camera, where it has one (gymnasium's
    MuJoCo tasks and dm_control's suite define cameras that follow the agent), else −1.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        width: int,
        height: int,
        camera: int | None = None,
    ) -> None:
        import mujoco

        if camera is not None and not -1 <= camera < model.ncam:
            raise InputError(
                f"camera must be -1 (a free camera following the body) or a camera of the "
                f"model, 0 … {model.ncam - 1}, got {camera}"
            )
        self._model, self._data = model, data
        self.backend, self._context = open_gl_context(width, height)
        # the off-screen buffer bounds the image; it only affects drawing, never the physics
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        self._scene = mujoco.MjvScene(model, maxgeom=10_000)
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        if camera is None:
            camera = 0 if model.ncam > 0 else -1
        if camera >= 0:
            self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
            self._camera.fixedcamid = camera
        else:
            mujoco.mjv_defaultFreeCamera(model, self._camera)
            self._camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
            self._camera.trackbodyid = min(1, model.nbody - 1)
        self._gpu = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._gpu)
        self._viewport = mujoco.MjrRect(0, 0, width, height)
        self._pixels = np.empty((height, width, 3), dtype=np.uint8)

    def render(self) -> NDArray[np.uint8]:
        """The scene now, shape (height, width, 3), top row first."""
        import mujoco

        self._context.make_current()
        mujoco.mjv_updateScene(
            self._model,
            self._data,
            self._option,
            None,
            self._camera,
            mujoco.mjtCatBit.mjCAT_ALL,
            self._scene,
        )
        mujoco.mjr_render(self._viewport, self._scene, self._gpu)
        mujoco.mjr_readPixels(self._pixels, None, self._viewport, self._gpu)
        return self._pixels[::-1].copy()  # OpenGL's first row is the bottom one

    def close(self) -> None:
        self._gpu.free()
        self._context.free()


def _physics(envs: VectorEnv, env_id: str) -> tuple[mujoco.MjModel, mujoco.MjData, float]:
    """The MuJoCo model and data of the single sub-env of ``envs``, and its step in seconds."""
    from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

    from seqpgm.rl.envs.dmc import DMCEnv

    task = envs.envs[0].unwrapped
    if isinstance(task, DMCEnv):
        physics = task.dm_env.physics
        return physics.model.ptr, physics.data.ptr, float(task.dm_env.control_timestep())
    if isinstance(task, MujocoEnv):
        return task.model, task.data, float(task.dt)
    raise InputError(
        f"{env_id!r} is not a MuJoCo task; seqpgm rl render draws gymnasium MuJoCo tasks "
        "(e.g. 'HalfCheetah-v5') and DeepMind Control tasks ('dmc:domain/task')"
    )


# --------------------------------------------------------------------------------------------
# One episode of a run
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RenderedEpisode:
    """The frames of one episode of a run, and what the agent did.

    Attributes
    ----------
    frames : ndarray of uint8, shape (n, height, width, 3)
        Unmarked frames of the kept steps.
    steps : ndarray of int64, shape (n,)
        The step (from 0) of each frame.
    skills : ndarray of int64, shape (n,), or None
        The skill active at each frame; None for an agent without skills (PPO).
    num_skills : int or None
    length : int
        Steps played (the episode's length, unless ``max_steps`` or the frame count cut it).
    episode_return : float
        Reward summed over those steps.
    ended : bool
        Whether the episode ended (terminated or truncated by the task) within them.
    seconds_per_step : float
        Simulated time of one step (the video plays at ``1 / seconds_per_step`` frames/s).
    algo, env_id, backend : str
        The agent's algorithm, its task, and the OpenGL backend that drew the frames.
    """

    frames: NDArray[np.uint8]
    steps: NDArray[np.int64]
    skills: NDArray[np.int64] | None
    num_skills: int | None
    length: int
    episode_return: float
    ended: bool
    seconds_per_step: float
    algo: str
    env_id: str
    backend: str

    def marked(self) -> NDArray[np.uint8]:
        """The frames with the active skill marked (:func:`mark_skills`)."""
        return mark_skills(self.frames, self.skills, self.num_skills)

    def captions(self) -> list[str]:
        """``"t = 50 (2.50 s)"`` for each frame."""
        return [f"t = {t} ({t * self.seconds_per_step:.2f} s)" for t in self.steps.tolist()]


def _check_positive(value: Any, name: str, allow_none: bool = True) -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise InputError(f"{name} must be a positive integer, got {value!r}")


def rollout_frames(
    run: str | os.PathLike[str],
    *,
    deterministic: bool = True,
    seed: int | None = None,
    max_steps: int | None = None,
    every: int = 1,
    max_frames: int | None = None,
    width: int = 480,
    height: int = 320,
    camera: int | None = None,
) -> RenderedEpisode:
    """Play one episode of a run's agent and draw every ``every``-th step.

    Parameters
    ----------
    run : path
        A run directory of ``seqpgm rl train`` (its ``final.pt``, else ``checkpoint.pt``).
    deterministic : bool
        Mean actions and the most likely skill (default), or samples.
    seed : int, optional
        Seeds the episode's reset and the agent's sampling; default the run's seed + 10 000,
        the first episode of ``seqpgm rl eval``.
    max_steps : int, optional
        Stop after this many steps (default: when the episode ends).
    every : int
        Draw steps 0, every, 2·every, …
    max_frames : int, optional
        Stop once this many frames are drawn.
    width, height : int
        Frame size in pixels.
    camera : int, optional
        A camera of the model, or −1 for a free camera following the agent's root body;
        default the model's first camera (gymnasium's MuJoCo tasks: the tracking camera).

    Raises
    ------
    InputError
        Bad arguments, or a task that is not simulated by MuJoCo.
    DataError
        The run holds no agent (neither final.pt nor checkpoint.pt), or it cannot be read.
    DependencyError
        Off-screen rendering is not available (see :func:`open_gl_context`).
    """
    from seqpgm.rl.algos import HierarchicalAlgorithm
    from seqpgm.rl.algos.base import OnPolicyAlgorithm
    from seqpgm.rl.envs import make_env
    from seqpgm.rl.training import _latest_agent_file

    for name, value in (("every", every), ("width", width), ("height", height)):
        _check_positive(value, name, allow_none=False)
    _check_positive(max_steps, "max_steps")
    _check_positive(max_frames, "max_frames")
    directory = Path(run)
    if not directory.is_dir():
        raise InputError(f"run {directory} is not a run directory")
    agent = OnPolicyAlgorithm.load(_latest_agent_file(directory))
    agent.close()  # its training envs; the episode runs in one of its own
    if seed is None:
        seed = agent.seed + _SEED_OFFSET
    agent.predict_generator.manual_seed(int(seed))
    envs = make_env(agent.env_id, int(seed), 1, asynchronous=False)
    try:
        model, data, seconds_per_step = _physics(envs, agent.env_id)
        renderer = _OffscreenRenderer(model, data, width, height, camera)
        try:
            played = _play(
                agent, envs, renderer, int(seed), deterministic, max_steps, every, max_frames
            )
        finally:
            renderer.close()
    finally:
        envs.close()
    frames, steps, skills, length, episode_return, ended = played
    hierarchical = isinstance(agent, HierarchicalAlgorithm)
    return RenderedEpisode(
        frames=frames,
        steps=steps,
        skills=skills if hierarchical else None,
        num_skills=agent.options.num_options if hierarchical else None,
        length=length,
        episode_return=episode_return,
        ended=ended,
        seconds_per_step=seconds_per_step,
        algo=agent.algo_name,
        env_id=agent.env_id,
        backend=renderer.backend,
    )


def _play(
    agent: OnPolicyAlgorithm,
    envs: VectorEnv,
    renderer: _OffscreenRenderer,
    seed: int,
    deterministic: bool,
    max_steps: int | None,
    every: int,
    max_frames: int | None,
) -> tuple[NDArray[np.uint8], NDArray[np.int64], NDArray[np.int64], int, float, bool]:
    """The episode loop of :func:`rollout_frames`: frames, their steps, the skill at each
    (``predict``'s state; meaningless for an agent without skills), steps played, return,
    and whether the episode ended."""
    frames, steps, skills = [], [], []
    obs, _ = envs.reset(seed=seed)
    state = None
    total, t, ended = 0.0, 0, False
    while not ended and (max_steps is None or t < max_steps):
        if max_frames is not None and len(frames) == max_frames:
            break
        action, state = agent.predict(obs, state, deterministic=deterministic)
        if t % every == 0:  # s_t, drawn before the action changes it
            frames.append(renderer.render())
            steps.append(t)
            skills.append(-1 if state is None else int(np.asarray(state).reshape(-1)[0]))
        obs, reward, terminated, truncated, _ = envs.step(action)
        total += float(reward[0])
        ended = bool(terminated[0] or truncated[0])
        t += 1
    return (
        np.stack(frames),
        np.asarray(steps, dtype=np.int64),
        np.asarray(skills, dtype=np.int64),
        t,
        total,
        ended,
    )


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------


def check_output(out: str | os.PathLike[str]) -> Path:
    """``out`` as a path whose suffix is one of :data:`OUTPUT_SUFFIXES` in an existing
    directory; anything else is an InputError (checked before any work is done)."""
    path = Path(out)
    if path.suffix.lower() not in OUTPUT_SUFFIXES:
        raise InputError(
            f"--out {path}: the suffix decides the format; use .mp4 (a video) or .png (a "
            f"frame strip), got {path.suffix or 'no suffix'!r}"
        )
    if path.is_dir():
        raise InputError(f"--out {path} is a directory; give a file name")
    if not path.parent.is_dir():
        raise InputError(f"--out {path}: the directory {path.parent} does not exist")
    return path


def write_png(path: str | os.PathLike[str], image: NDArray[np.uint8]) -> Path:
    """Write an RGB image (height, width, 3) as PNG, atomically."""
    from PIL import Image

    from seqpgm._util.io import atomic_write

    picture = Image.fromarray(np.ascontiguousarray(image))
    return atomic_write(path, lambda tmp: picture.save(tmp, format="PNG"))


def write_mp4(path: str | os.PathLike[str], frames: NDArray[np.uint8], fps: float) -> Path:
    """Write frames (n, height, width, 3), even sizes, as an H.264 MP4, atomically.

    Needs imageio with its ffmpeg plugin (``pip install 'imageio[ffmpeg]'``, part of the rl
    extra), whose wheel ships an ffmpeg binary.
    """
    from seqpgm._util.io import atomic_write

    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401  (imageio's FFMPEG plugin needs it)
    except ImportError as exc:
        raise DependencyError(
            f"writing an MP4 needs imageio and imageio-ffmpeg ({exc}); install them with "
            "pip install 'imageio[ffmpeg]' (part of seqpgm[rl]), or write a .png strip"
        ) from None
    frames = _check_frames(frames)
    if frames.shape[1] % 2 or frames.shape[2] % 2:
        raise InputError(
            f"an MP4 (H.264) needs an even width and height, got {frames.shape[2]}×"
            f"{frames.shape[1]}"
        )

    def write(tmp: Path) -> None:
        # imageio picks its writer by the file's suffix, which atomic_write's temporary name
        # lacks: write beside it under a .mp4 name, then move the file there
        video = tmp.with_name(tmp.name + ".mp4")
        try:
            with imageio.get_writer(
                video, fps=fps, codec="libx264", pixelformat="yuv420p", macro_block_size=1
            ) as writer:
                for frame in frames:
                    writer.append_data(frame)
            os.replace(video, tmp)
        finally:
            video.unlink(missing_ok=True)

    return atomic_write(path, write)


def render_run(
    run: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    deterministic: bool = True,
    seed: int | None = None,
    max_steps: int | None = None,
    every: int | None = None,
    frames: int | None = None,
    columns: int | None = None,
    width: int = 480,
    height: int = 320,
    camera: int | None = None,
) -> RenderedEpisode:
    """Render one episode of a run to ``out``: an MP4 of every ``every``-th step, or a PNG
    strip of them, the active skill marked on each frame (agents without skills: unmarked).

    Parameters
    ----------
    run, deterministic, seed, max_steps, width, height, camera
        As for :func:`rollout_frames`.
    out : path
        ``*.mp4`` or ``*.png``; the suffix decides the format.
    every : int, optional
        Steps between frames: default 1 for a video, 25 for a strip.
    frames : int, optional
        At most this many frames: default all of the episode for a video, 8 for a strip
        (the episode then stops at the last frame's step).
    columns : int, optional
        Frames per row of a strip (default: all in one row).

    Returns
    -------
    RenderedEpisode
        What was drawn (the frames unmarked).
    """
    path = check_output(out)
    strip = path.suffix.lower() == ".png"
    if every is None:
        every = DEFAULT_STRIP_EVERY if strip else 1
    if frames is None and strip:
        frames = DEFAULT_STRIP_FRAMES
    for name, value in (("every", every), ("frames", frames), ("columns", columns)):
        _check_positive(value, name)  # under the names render_run takes them by
    _check_positive(width, "width", allow_none=False)
    _check_positive(height, "height", allow_none=False)
    if not strip and (width % 2 or height % 2):  # refused before the episode is played
        raise InputError(f"an MP4 (H.264) needs an even width and height, got {width}×{height}")
    episode = rollout_frames(
        run,
        deterministic=deterministic,
        seed=seed,
        max_steps=max_steps,
        every=every,
        max_frames=frames,
        width=width,
        height=height,
        camera=camera,
    )
    if strip:
        write_png(path, frame_strip(episode.marked(), episode.captions(), columns))
    else:
        write_mp4(path, episode.marked(), 1.0 / (episode.seconds_per_step * every))
    return episode
