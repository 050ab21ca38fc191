"""Calibration boards: the board spec string, corner positions and the printed image.

A board is named by a spec string (as in ``take.json`` and ``truth/boards.json``)::

    chessboard:COLSxROWS:SQUARE_M                                   e.g. chessboard:9x6:0.035
    charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT[:legacy][:inverted]    e.g. charuco:5x7:0.04:0.03:DICT_4X4_50

For a chessboard COLS x ROWS counts **inner corners** (OpenCV's ``patternSize``); for ChArUco it
counts **squares** (as ``cv2.aruco.CharucoBoard((COLS, ROWS), ...)`` does), so a ChArUco board has
``(COLS-1) x (ROWS-1)`` corners. ``legacy`` selects OpenCV's pre-4.6 ChArUco layout
(``setLegacyPattern(True)``, needed for calib.io boards with an even number of rows);
``inverted`` a white-on-black print.

Board frame (metres): origin at the first inner corner, +x along a row of corners (columns),
+y down the rows, +z into the board (away from the printed face), so corner ``k = j*C + i`` lies
at ``(i*square, j*square, 0)`` where ``C`` is the number of corners per row. For a chessboard this
is OpenCV's ``findChessboardCorners`` order; for ChArUco, ``k`` is the ChArUco corner id and the
frame is OpenCV's CharucoBoard object frame shifted by ``-square`` in x and y (OpenCV puts the
board's outer top-left corner at its origin, and corner id 0 at ``(square, square, 0)``).

The printed board (:meth:`BoardSpec.texture`) has a white margin one square wide. Seen from the
printed side with +x to the right and +y down, the top-left square of a chessboard is black; a
ChArUco board is drawn by OpenCV's ``CharucoBoard.generateImage``.

Detector orders (measured with OpenCV 4.14 on renders of this print and on OpenCV's own 9x6
stereo images): for a chessboard that is not 180-degree symmetric (``cols + rows`` odd, e.g. 9x6)
the classic ``findChessboardCorners`` returns the corners in :meth:`BoardSpec.object_points`
order whatever the in-plane rotation, and ``findChessboardCornersSB`` returns them in exactly the
reverse order (corner N-1 first). A symmetric chessboard (``cols + rows`` even) cannot be told
from its 180-degree rotation, and both detectors may return either order.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from capture.errors import InputError

__all__ = ["BoardSpec", "parse_board_spec", "BOARD_SPEC_EXAMPLES"]

BOARD_SPEC_EXAMPLES = ("chessboard:9x6:0.035", "charuco:5x7:0.04:0.03:DICT_4X4_50")
"""Valid spec strings quoted in error messages."""

_SIZE_RE = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")


def _fail(spec, why: str) -> InputError:
    return InputError(
        f"board spec {spec!r}: {why}; expected e.g. '{BOARD_SPEC_EXAMPLES[0]}' "
        f"(chessboard: inner corners COLSxROWS, square in metres) or '{BOARD_SPEC_EXAMPLES[1]}' "
        "(charuco: squares COLSxROWS, square and marker side in metres, an OpenCV ArUco dictionary, "
        "then optionally ':legacy' and/or ':inverted')"
    )


def _aruco_dictionary_id(name: str) -> int:
    import cv2

    key = name.strip().upper()
    if not key.startswith("DICT_"):
        key = "DICT_" + key
    value = getattr(cv2.aruco, key, None)
    if not isinstance(value, int):
        raise KeyError(key)
    return value


@dataclass(frozen=True)
class BoardSpec:
    """A calibration board.

    Parameters
    ----------
    kind : str
        ``"chessboard"`` or ``"charuco"``.
    cols, rows : int
        Chessboard: inner corners per row / per column. ChArUco: squares across / down.
    square_m : float
        Side of one square, metres.
    marker_m : float or None
        ChArUco marker side, metres (< ``square_m``); None for a chessboard.
    dictionary : str or None
        ChArUco ArUco dictionary name, e.g. ``"DICT_4X4_50"``; None for a chessboard.
    legacy : bool
        ChArUco: OpenCV's pre-4.6 layout (``setLegacyPattern(True)``).
    inverted : bool
        ChArUco: printed white on black.
    """

    kind: str
    cols: int
    rows: int
    square_m: float
    marker_m: float | None = None
    dictionary: str | None = None
    legacy: bool = False
    inverted: bool = False

    def __post_init__(self):
        if self.kind not in ("chessboard", "charuco"):
            raise _fail(str(self.kind), f"unknown board kind {self.kind!r}")
        minimum = 2 if self.kind == "chessboard" else 3
        if not (isinstance(self.cols, int) and isinstance(self.rows, int)) or min(self.cols, self.rows) < minimum:
            raise _fail(self.spec_string_unchecked(), f"COLSxROWS must be integers >= {minimum}")
        if not (np.isfinite(self.square_m) and self.square_m > 0):
            raise _fail(self.spec_string_unchecked(), "the square side must be a positive number of metres")
        if self.kind == "chessboard":
            if self.marker_m is not None or self.dictionary is not None or self.legacy or self.inverted:
                raise _fail(self.spec_string_unchecked(), "a chessboard takes no marker, dictionary, legacy or inverted")
        else:
            if self.marker_m is None or not (np.isfinite(self.marker_m) and 0 < self.marker_m < self.square_m):
                raise _fail(self.spec_string_unchecked(), "the marker side must be positive and smaller than the square")
            if self.dictionary is None:
                raise _fail(self.spec_string_unchecked(), "a ChArUco board needs an ArUco dictionary")
            try:
                _aruco_dictionary_id(self.dictionary)
            except KeyError:
                raise _fail(self.spec_string_unchecked(), f"unknown ArUco dictionary {self.dictionary!r}") from None
            object.__setattr__(self, "dictionary", "DICT_" + self.dictionary.strip().upper().removeprefix("DICT_"))
            n_markers = (self.cols * self.rows) // 2
            import cv2

            size = cv2.aruco.getPredefinedDictionary(_aruco_dictionary_id(self.dictionary)).bytesList.shape[0]
            if n_markers > size:
                raise _fail(
                    self.spec_string_unchecked(),
                    f"the board needs {n_markers} markers but {self.dictionary} has only {size}",
                )
        object.__setattr__(self, "square_m", float(self.square_m))
        if self.marker_m is not None:
            object.__setattr__(self, "marker_m", float(self.marker_m))

    # -- naming ---------------------------------------------------------------------------
    def spec_string_unchecked(self) -> str:
        """The spec string, without validation (used in error messages)."""

        def num(v) -> str:
            return f"{v:g}" if isinstance(v, (int, float)) else str(v)

        head = f"{self.kind}:{self.cols}x{self.rows}:{num(self.square_m)}"
        if self.kind != "charuco":
            return head
        s = f"{head}:{num(self.marker_m)}:{self.dictionary}"
        return s + (":legacy" if self.legacy else "") + (":inverted" if self.inverted else "")

    @property
    def spec(self) -> str:
        """The canonical spec string (``parse_board_spec(b.spec) == b``)."""
        return self.spec_string_unchecked()

    def __str__(self) -> str:
        return self.spec

    # -- geometry ---------------------------------------------------------------------------
    @property
    def corners_per_row(self) -> int:
        """Corners along x (OpenCV ``patternSize[0]``)."""
        return self.cols if self.kind == "chessboard" else self.cols - 1

    @property
    def corners_per_col(self) -> int:
        """Corners along y (OpenCV ``patternSize[1]``)."""
        return self.rows if self.kind == "chessboard" else self.rows - 1

    @property
    def pattern_size(self) -> tuple[int, int]:
        """``(corners_per_row, corners_per_col)``, the ``patternSize`` of ``findChessboardCorners``."""
        return (self.corners_per_row, self.corners_per_col)

    @property
    def n_corners(self) -> int:
        """Number of corners N."""
        return self.corners_per_row * self.corners_per_col

    @property
    def squares(self) -> tuple[int, int]:
        """Printed squares ``(across, down)``."""
        return (self.cols + 1, self.rows + 1) if self.kind == "chessboard" else (self.cols, self.rows)

    def object_points(self) -> np.ndarray:
        """Corner positions in the board frame, in OpenCV's detection order.

        Returns
        -------
        points_board : (N, 3) float64, metres, board frame
            Corner ``k = j * corners_per_row + i`` at ``(i * square_m, j * square_m, 0)``; for
            ChArUco ``k`` is the corner id.
        """
        i, j = np.meshgrid(np.arange(self.corners_per_row), np.arange(self.corners_per_col))
        pts = np.zeros((self.n_corners, 3))
        pts[:, 0] = i.ravel() * self.square_m
        pts[:, 1] = j.ravel() * self.square_m
        return pts

    def extent_m(self) -> tuple[float, float, float, float]:
        """Board-frame rectangle covered by :meth:`texture` (the print and its white margin).

        Returns
        -------
        (x0, y0, x1, y1) : floats, metres, board frame
            The texture's left/top edge is at ``(x0, y0)``, its right/bottom edge at ``(x1, y1)``.
        """
        sx, sy = self.squares
        s = self.square_m
        return (-2.0 * s, -2.0 * s, sx * s, sy * s)

    # -- OpenCV objects and the printed image --------------------------------------------------
    def aruco_dictionary(self):
        """The ``cv2.aruco.Dictionary`` of a ChArUco board."""
        import cv2

        if self.kind != "charuco":
            raise InputError(f"board {self.spec}: a chessboard has no ArUco dictionary")
        return cv2.aruco.getPredefinedDictionary(_aruco_dictionary_id(self.dictionary))

    def cv_charuco_board(self):
        """The ``cv2.aruco.CharucoBoard`` for this spec (legacy pattern set as specified).

        Its object points are in OpenCV's board frame: add ``(square_m, square_m, 0)`` to
        :meth:`object_points` to get ``board.getChessboardCorners()``.
        """
        import cv2

        if self.kind != "charuco":
            raise InputError(f"board {self.spec}: not a ChArUco board")
        board = cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_m, self.marker_m, self.aruco_dictionary())
        board.setLegacyPattern(bool(self.legacy))
        return board

    def texture(self, px_per_square: int = 64) -> np.ndarray:
        """The printed board with a white margin of one square.

        Parameters
        ----------
        px_per_square : int
            Texels per square side (>= 8; ChArUco markers need about 6 per bit to be crisp).

        Returns
        -------
        image : (H, W) uint8
            ``H = (squares_down + 2) * px_per_square``, ``W = (squares_across + 2) * px_per_square``.
            Texel column ``u`` (edges at integers) is board x ``x0 + u * square_m / px_per_square``
            with ``x0`` from :meth:`extent_m`; likewise rows and y. Square edges lie exactly on
            texel edges. Inverted boards are returned inverted (margin black).
        """
        if not isinstance(px_per_square, (int, np.integer)) or px_per_square < 8:
            raise InputError(f"board {self.spec}: px_per_square must be an integer >= 8, got {px_per_square!r}")
        p = int(px_per_square)
        sx, sy = self.squares
        W, H = (sx + 2) * p, (sy + 2) * p
        if self.kind == "chessboard":
            iy, ix = np.mgrid[0:H, 0:W] // p
            inside = (ix >= 1) & (ix <= sx) & (iy >= 1) & (iy <= sy)
            black = inside & ((ix - 1 + iy - 1) % 2 == 0)
            img = np.where(black, 0, 255).astype(np.uint8)
        else:
            img = self.cv_charuco_board().generateImage((W, H), marginSize=p, borderBits=1)
            img = np.ascontiguousarray(img, dtype=np.uint8)
        if self.inverted:
            img = 255 - img
        return img


def parse_board_spec(spec: str) -> BoardSpec:
    """Parse a board spec string.

    Parameters
    ----------
    spec : str
        ``chessboard:COLSxROWS:SQUARE_M`` (inner corners) or
        ``charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT[:legacy][:inverted]`` (squares).

    Returns
    -------
    BoardSpec

    Raises
    ------
    InputError
        Malformed spec; the message quotes a valid example.
    """
    if isinstance(spec, BoardSpec):
        return spec
    if not isinstance(spec, str):
        raise _fail(spec, f"expected a string, got {type(spec).__name__}")
    parts = [p.strip() for p in spec.strip().split(":")]
    kind = parts[0].lower()
    if kind not in ("chessboard", "charuco"):
        raise _fail(spec, f"unknown board kind {parts[0]!r}")
    n_fixed = 3 if kind == "chessboard" else 5
    if len(parts) < n_fixed:
        raise _fail(spec, f"a {kind} spec needs {n_fixed} ':'-separated fields, got {len(parts)}")
    m = _SIZE_RE.match(parts[1])
    if not m:
        raise _fail(spec, f"size {parts[1]!r} is not COLSxROWS")
    cols, rows = int(m.group(1)), int(m.group(2))
    try:
        square = float(parts[2])
    except ValueError:
        raise _fail(spec, f"square side {parts[2]!r} is not a number") from None
    if kind == "chessboard":
        if len(parts) > 3:
            raise _fail(spec, f"unexpected fields after the square side: {':'.join(parts[3:])!r}")
        return BoardSpec("chessboard", cols, rows, square)
    try:
        marker = float(parts[3])
    except ValueError:
        raise _fail(spec, f"marker side {parts[3]!r} is not a number") from None
    flags = [p.lower() for p in parts[5:]]
    unknown = [f for f in flags if f not in ("legacy", "inverted")]
    if unknown or len(set(flags)) != len(flags):
        raise _fail(spec, f"unknown or repeated option(s) {':'.join(parts[5:])!r}")
    return BoardSpec(
        "charuco", cols, rows, square, marker, parts[4], legacy="legacy" in flags, inverted="inverted" in flags
    )
