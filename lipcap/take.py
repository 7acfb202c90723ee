"""The take workspace: every path of a take folder, named in one place.

A take (or a calibration-board session) is a folder that the stages share;
each stage reads its predecessors' artefacts by the names given here, and
no other module formats a frame file name or joins a take's sub-paths::

    TAKE/take.json                        what made the take (rendered takes)
    TAKE/rig.yaml                         the calibration the stages use (or ``--rig RIG.yaml``)
    TAKE/images/<camera>/<frame>.png      a camera's frames (any naming: :mod:`lipcap.frames`)
    TAKE/phones/<sentence>.phn            phone labels
    TAKE/surfaces/<frame>.ply|.json       lipcap reconstruct: mesh and its record
    TAKE/surfaces/quality.json            all frames' figures
    TAKE/surfaces/.prior/<camera>/<frame>.npy  the matcher's disparity, the next frame's prior
    TAKE/depth/<camera>/<frame>.npy       with --save-depth (and confidence/)
    TAKE/registered/                      lipcap register: the mesh sequence
    TAKE/registered.work/<frame>.npy|json its finished frames
    TAKE/.work/                           a stage's scratch space
    TAKE/truth/...                        a rendered take's ground truth (:class:`Truth`)

``<frame>`` is the frame number zero-padded to six digits
(:func:`frame_name`). Finding and reading a camera's frames, whatever their
naming, is :mod:`lipcap.frames`' (the image-source layer); this module only
names them where lipcap writes them.

**Truth is only for judging**: :attr:`Take.truth` is for ``sample_rigs``
(which writes it) and the benchmarks and tests (which compare against it);
no stage reads it.
"""

from __future__ import annotations

from pathlib import Path

from lipcap.errors import LipcapError

__all__ = ["FRAME_DIGITS", "BoardSession", "Take", "Truth", "frame_file", "frame_name", "is_frame_name"]

#: Digits of the frame numbers in the names lipcap writes (``000012.png``).
FRAME_DIGITS = 6

RIG = "rig.yaml"
IMAGES = "images"
SURFACES = "surfaces"
REGISTERED = "registered"
TRUTH = "truth"
PHONES = "phones"
WORK = ".work"
QUALITY = "quality.json"
PRIOR = ".prior"


def frame_name(frame: int) -> str:
    """The stem of frame ``frame``'s files as lipcap writes them: ``000012`` (at least six digits).

    Raises
    ------
    ValueError
        When ``frame`` is negative or not an integer.
    """
    if isinstance(frame, bool) or int(frame) != frame or frame < 0:
        raise ValueError(f"frame must be a whole number >= 0, not {frame!r}")
    return f"{int(frame):0{FRAME_DIGITS}d}"


def frame_file(frame: int, suffix: str = ".png", *, stem: str = "") -> str:
    """The file name of frame ``frame``: ``<stem><frame_name><suffix>`` (e.g. ``000012.png``, ``frame_000003.obj``)."""
    return f"{stem}{frame_name(frame)}{suffix}"


def is_frame_name(stem: str) -> bool:
    """Whether ``stem`` is a frame name exactly as :func:`frame_name` writes it (``000012``, not ``12``)."""
    return stem.isascii() and stem.isdigit() and frame_name(int(stem)) == stem


class _Folder:
    def __init__(self, root):
        if not isinstance(root, (str, Path)):
            raise TypeError(f"root must be a path, not {type(root).__name__}")
        self.root = Path(root)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.root)!r})"

    def __fspath__(self) -> str:
        return str(self.root)

    @property
    def images(self) -> Path:
        """``images/``: one folder (or video) per camera."""
        return self.root / IMAGES

    def camera_dir(self, camera: str) -> Path:
        """``images/<camera>/``: the camera's frames (read them with :mod:`lipcap.frames`)."""
        return self.images / camera

    def image(self, camera: str, frame: int, suffix: str = ".png") -> Path:
        """``images/<camera>/<frame>.png``: where lipcap's renderers write a camera's frame."""
        return self.camera_dir(camera) / frame_file(frame, suffix)


class Truth:
    """The ground truth of a rendered take or board session (``truth/``), written by ``sample_rigs``.

    Only ``sample_rigs``, the benchmarks and the tests use it: a stage never
    reads the truth.

    Parameters
    ----------
    root : path-like
        The ``truth/`` folder.
    """

    def __init__(self, root):
        self.root = Path(root)

    @property
    def rig(self) -> Path:
        """``truth/rig.yaml``: the calibration the images were rendered with."""
        return self.root / RIG

    @property
    def mesh(self) -> Path:
        """``truth/mesh/``: the rendered mesh sequence (rig frame)."""
        return self.root / "mesh"

    @property
    def reference(self) -> Path:
        return self.root / "reference.npy"

    @property
    def lip_outline(self) -> Path:
        return self.root / "lip_outline.npy"

    @property
    def markers(self) -> Path:
        """``truth/markers.json``: the marker layout on the reference face."""
        return self.root / "markers.json"

    @property
    def markers_3d(self) -> Path:
        return self.root / "markers_3d.npy"

    def markers_uv(self, camera: str) -> Path:
        return self.root / "markers_uv" / f"{camera}.npy"

    def markers_visible(self, camera: str) -> Path:
        return self.root / "markers_visible" / f"{camera}.npy"

    @property
    def projectors(self) -> Path:
        return self.root / "projectors.yaml"

    def depth(self, camera: str, frame: int) -> Path:
        """``truth/depth/<camera>/<frame>.npy``: true camera-frame z on the camera's distorted grid."""
        return self.root / "depth" / camera / frame_file(frame, ".npy")

    @property
    def visible_dir(self) -> Path:
        """``truth/.visible/``: per-frame marker visibility while a take is rendered (removed when complete)."""
        return self.root / ".visible"

    def visible(self, frame: int) -> Path:
        return self.visible_dir / frame_file(frame, ".npy")

    # board sessions
    @property
    def session(self) -> Path:
        """``truth/session.json``: a board session's settings."""
        return self.root / "session.json"

    @property
    def board_poses(self) -> Path:
        return self.root / "board_poses.npy"

    def corners(self, camera: str) -> Path:
        return self.root / "corners" / f"{camera}.npy"


class Take(_Folder):
    """The paths of one take folder.

    Parameters
    ----------
    root : path-like
        The take folder.

    Examples
    --------
    >>> t = Take("TAKE")
    >>> t.surface(12).as_posix()
    'TAKE/surfaces/000012.ply'
    >>> t.truth.rig.as_posix()
    'TAKE/truth/rig.yaml'
    """

    @property
    def rig_path(self) -> Path:
        """``rig.yaml``: the take's calibration (the stages' default rig)."""
        return self.root / RIG

    @property
    def take_json(self) -> Path:
        return self.root / "take.json"

    def rig_file(self, rig=None) -> Path:
        """The rig a stage uses: ``rig`` where given, else ``rig.yaml`` of the take.

        Raises
        ------
        LipcapError
            One line when ``rig`` is given but is no file, or when it is not
            given and the take has no ``rig.yaml``.
        """
        if rig is not None:
            p = Path(rig)
            if not p.is_file():
                raise LipcapError(f"{p}: no such rig file (--rig); give the rig.yaml that lipcap calibrate wrote")
            return p
        if not self.rig_path.is_file():
            raise LipcapError(f"{self.root}: no rig.yaml; calibrate the rig (lipcap calibrate ... -o RIG.yaml) and pass "
                              f"--rig RIG.yaml or copy it to {self.rig_path}")
        return self.rig_path

    def check_rig_cameras(self, rig_path, rig, frames: dict) -> None:
        """Refuse a rig whose cameras do not match the take's images: each camera's folder and image size.

        Parameters
        ----------
        rig_path : path-like
            The rig file (named in the message).
        rig : lipcap.rigfile.Rig
        frames : dict
            Camera -> its frames (frame number -> image file or video frame,
            :func:`lipcap.frames.list_frames`); the first frame of each is
            read and compared with the rig's size for that camera.

        Raises
        ------
        LipcapError
            One line naming the rig file and the camera: a camera with no
            folder or video in ``images/``, or images of another size.
        """
        from lipcap.frames import camera_sources, read_frame  # lipcap.frames names its files through this module

        sources = camera_sources(self.images)
        for cam, fr in frames.items():
            if cam not in sources:
                raise LipcapError(f"{rig_path}: camera {cam!r} has no folder or video in {self.images} "
                                  f"(cameras there: {', '.join(sorted(sources)) or 'none'})")
            if not fr:
                continue
            first = fr[min(fr)]
            img = read_frame(first)
            w, h = rig[cam].size
            if (img.shape[1], img.shape[0]) != (w, h):
                raise LipcapError(f"{rig_path}: camera {cam!r} is {w}x{h} in the rig but its images are "
                                  f"{img.shape[1]}x{img.shape[0]} ({first}); give the rig calibrated for these cameras")

    @property
    def phones_dir(self) -> Path:
        return self.root / PHONES

    def phones(self, sentence: str) -> Path:
        """``phones/<sentence>.phn``: a sentence's TIMIT phone labels."""
        return self.phones_dir / f"{sentence}.phn"

    @property
    def work(self) -> Path:
        """``.work/``: scratch space of a stage (never a result)."""
        return self.root / WORK

    # -- reconstruction
    def surfaces(self, folder=None) -> Path:
        """The surfaces folder: ``surfaces/``, or ``folder`` (a name inside the take or an absolute path)."""
        return self.root / (SURFACES if folder is None else folder)

    def surface(self, frame: int, folder=None) -> Path:
        """``surfaces/<frame>.ply``: frame ``frame``'s fused mesh."""
        return self.surfaces(folder) / frame_file(frame, ".ply")

    def surface_record(self, frame: int, folder=None) -> Path:
        """``surfaces/<frame>.json``: the frame's figures, key and files' record."""
        return self.surfaces(folder) / frame_file(frame, ".json")

    def quality(self, folder=None) -> Path:
        """``surfaces/quality.json``: all frames' figures and the last run's failures."""
        return self.surfaces(folder) / QUALITY

    def prior(self, frame: int, camera: str, folder=None) -> Path:
        """``surfaces/.prior/<camera>/<frame>.npy``: a pair's rectified disparity (reference ``camera``),
        the prior of the next frame's matching (work area of the surfaces, never a result)."""
        return self.surfaces(folder) / PRIOR / camera / frame_file(frame, ".npy")

    def depth_map(self, folder: str, camera: str, frame: int) -> Path:
        """``<folder>/<camera>/<frame>.npy`` (``depth/`` or ``confidence/`` of reconstruct --save-depth)."""
        return self.root / folder / camera / frame_file(frame, ".npy")

    # -- registration
    def registered(self, out=None) -> Path:
        """The registered mesh sequence: ``registered/`` or ``out``."""
        return self.root / REGISTERED if out is None else Path(out)

    def registered_work(self, out=None) -> Path:
        """The finished frames of registration: ``registered.work/`` beside the sequence."""
        r = self.registered(out)
        return r.with_name(r.name + WORK)

    @staticmethod
    def work_frame(work, frame: int, suffix: str = ".npy") -> Path:
        """``<work>/<frame>.npy`` (or ``.json``): one finished frame in a stage's work folder."""
        return Path(work) / frame_file(frame, suffix)

    # -- truth
    @property
    def truth(self) -> Truth:
        """``truth/``: a rendered take's ground truth (judging only; see :class:`Truth`)."""
        return Truth(self.root / TRUTH)


class BoardSession(_Folder):
    """The paths of a calibration-board session (``lipcap rig boards``).

    ``board.txt`` (the printed board's spec, as ``lipcap calibrate --board``
    reads it), ``images/<camera>/<view>.png`` and ``truth/`` (the true rig,
    board poses and corners).
    """

    @property
    def board_txt(self) -> Path:
        return self.root / "board.txt"

    @property
    def truth(self) -> Truth:
        return Truth(self.root / TRUTH)
