"""The frame sequence number stamped into the pixels, so it survives a real analog capture.

Over zenoh the header carries the sequence number, but a real camera or framegrabber delivers
only pixels. To keep frame matching (which steering command answers which frame) and latency
measurement working through such a path, the simulator may stamp ``seq mod 2**16`` into a strip
at the top of the picture (sky, above any road mark the System-PC looks for) and the System-PC
reads it back.

Code layout (fractions of the image, so it scales with the resolution): 2 rows of 12 bits each
between ``x0_frac`` and ``x1_frac``, starting at ``y0_frac``, each row ``row_height_frac`` tall.
The 24 bits are the 16-bit value followed by its CRC-8 (poly 0x07, xorout 0x55), most
significant bit first. Every bit is Manchester coded as a pair of cells, bright-dark for 1 and
dark-bright for 0, so a bit is read by *comparing* two neighbouring cells: immune to brightness
and contrast drift, flicker bands and vignetting.

Decoding is robust to the noise presets of `bridge.noise`:

* the reader searches a small grid of horizontal offsets, horizontal scales and vertical offsets
  (camera perspective, time-base wander) and keeps the alignment with the largest total
  Manchester contrast;
* it averages the inner part of each cell (additive noise, blur, jitter);
* it reads the two video fields separately: with interlace combing the odd field still shows the
  previous frame's code, so each field is decoded on its own and the newer value wins;
* the CRC rejects a misread (a torn or dropped-out strip gives None, not a wrong number), and a
  minimum contrast rejects pictures that carry no code at all.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from bridge.errors import LinkConfigError

SEQ_BITS = 16
SEQ_MODULUS = 1 << SEQ_BITS
_CRC_BITS = 8
_TOTAL_BITS = SEQ_BITS + _CRC_BITS


def crc8(value: int, nbits: int = SEQ_BITS) -> int:
    """CRC-8 (poly 0x07, init 0, xorout 0x55) of the ``nbits`` low bits of ``value``, MSB first."""
    crc = 0
    for i in range(nbits - 1, -1, -1):
        bit = (value >> i) & 1
        top = (crc >> 7) & 1
        crc = (crc << 1) & 0xFF
        if top ^ bit:
            crc ^= 0x07
    return crc ^ 0x55


def _to_bits(value: int) -> np.ndarray:
    word = ((value & (SEQ_MODULUS - 1)) << _CRC_BITS) | crc8(value & (SEQ_MODULUS - 1))
    return np.array([(word >> (_TOTAL_BITS - 1 - i)) & 1 for i in range(_TOTAL_BITS)], dtype=bool)


def _from_bits(bits: np.ndarray) -> int | None:
    word = 0
    for b in bits:
        word = (word << 1) | int(b)
    value, crc = word >> _CRC_BITS, word & 0xFF
    return value if crc8(value) == crc else None


def is_newer(a: int, b: int) -> bool:
    """True when 16-bit value ``a`` follows ``b`` (serial-number arithmetic, RFC 1982)."""
    d = (a - b) % SEQ_MODULUS
    return 0 < d < SEQ_MODULUS // 2


def unwrap(seq16: int, previous: int | None) -> int:
    """The full sequence number nearest to ``previous`` whose low 16 bits are ``seq16``."""
    if previous is None:
        return seq16
    base = previous - (previous % SEQ_MODULUS)
    candidates = (base - SEQ_MODULUS + seq16, base + seq16, base + SEQ_MODULUS + seq16)
    best = min(candidates, key=lambda c: abs(c - previous))
    return max(best, 0)


@dataclass(frozen=True)
class SeqCodeLayout:
    """Where the code sits, as fractions of the image (see the module docstring)."""

    x0_frac: float = 0.04
    x1_frac: float = 0.96
    y0_frac: float = 0.025
    row_height_frac: float = 0.05
    rows: int = 2
    bright_level: int = 235
    dark_level: int = 20
    # decoder search ranges (fractions of the image) and acceptance
    search_dx_frac: float = 0.03
    search_scale_rel: float = 0.04
    search_dy_frac: float = 0.015
    min_contrast_levels: float = 25.0

    def __post_init__(self) -> None:
        if not (0 <= self.x0_frac < self.x1_frac <= 1):
            raise LinkConfigError("seqcode: need 0 <= x0_frac < x1_frac <= 1")
        if self.rows < 1 or _TOTAL_BITS % self.rows:
            raise LinkConfigError(f"seqcode: rows must divide {_TOTAL_BITS}")
        if not (self.y0_frac >= 0 and self.y0_frac + self.rows * self.row_height_frac <= 1):
            raise LinkConfigError("seqcode: the code does not fit in the image height")
        if not (0 <= self.dark_level < self.bright_level <= 255):
            raise LinkConfigError("seqcode: need 0 <= dark_level < bright_level <= 255")

    @property
    def bits_per_row(self) -> int:
        return _TOTAL_BITS // self.rows

    @property
    def cells_per_row(self) -> int:
        return 2 * self.bits_per_row

    @property
    def bottom_frac(self) -> float:
        """The lowest image row the code touches, as a fraction of the height."""
        return self.y0_frac + self.rows * self.row_height_frac

    def min_size_px(self) -> tuple[int, int]:
        """Smallest (width, height) at which cells are >= 4 px wide and rows >= 6 px tall."""
        w = int(np.ceil(4 * self.cells_per_row / (self.x1_frac - self.x0_frac)))
        h = int(np.ceil(6 / self.row_height_frac))
        return w, h


DEFAULT_LAYOUT = SeqCodeLayout()


class SeqCode:
    """Stamp and read the 16-bit frame number code of a `SeqCodeLayout`."""

    def __init__(self, layout: SeqCodeLayout = DEFAULT_LAYOUT) -> None:
        self.layout = layout
        self._geometry_cache: dict[tuple[int, int, int, int], _FieldGeometry] = {}

    # ----------------------------------------------------------------------------- geometry
    def _cell_edges_x(self, w: int) -> np.ndarray:
        lay = self.layout
        return (
            lay.x0_frac * w
            + (lay.x1_frac - lay.x0_frac) * w * np.arange(lay.cells_per_row + 1) / lay.cells_per_row
        )

    def _row_top_y(self, h: int, r: int) -> float:
        lay = self.layout
        return (lay.y0_frac + r * lay.row_height_frac) * h

    def _check_size(self, image: np.ndarray) -> bool:
        min_w, min_h = self.layout.min_size_px()
        return image.shape[1] >= min_w and image.shape[0] >= min_h

    # ----------------------------------------------------------------------------- stamp
    def stamp(self, image: np.ndarray, seq: int) -> np.ndarray:
        """Write ``seq mod 2**16`` into ``image`` in place (gray or BGR) and return it."""
        if image.dtype != np.uint8 or image.ndim not in (2, 3):
            raise LinkConfigError("seqcode: stamp needs a uint8 gray or BGR image")
        if not self._check_size(image):
            raise LinkConfigError(
                f"seqcode: image {image.shape[1]}x{image.shape[0]} is smaller than "
                f"{self.layout.min_size_px()}"
            )
        lay = self.layout
        h, w = image.shape[:2]
        bits = _to_bits(int(seq) % SEQ_MODULUS)
        xs = np.rint(self._cell_edges_x(w)).astype(int)
        bpr = lay.bits_per_row
        for r in range(lay.rows):
            y0 = int(round(self._row_top_y(h, r)))
            y1 = int(round(self._row_top_y(h, r + 1)))
            for i in range(bpr):
                bit = bits[r * bpr + i]
                first, second = (
                    (lay.bright_level, lay.dark_level)
                    if bit
                    else (lay.dark_level, lay.bright_level)
                )
                image[y0:y1, xs[2 * i] : xs[2 * i + 1]] = first
                image[y0:y1, xs[2 * i + 1] : xs[2 * i + 2]] = second
        return image

    # ----------------------------------------------------------------------------- decode
    def decode(self, image: np.ndarray) -> int | None:
        """The stamped 16-bit value, or None when no valid code is found."""
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3):
            return None
        if image.ndim == 3 and image.shape[2] != 3:
            return None
        if not self._check_size(image):
            return None
        lay = self.layout
        h, w = image.shape[:2]
        margin = int(np.ceil(lay.search_dy_frac * h)) + 1
        top = max(0, int(np.floor(lay.y0_frac * h)) - margin)
        bottom = min(h, int(np.ceil(lay.bottom_frac * h)) + margin)
        band = image[top:bottom]
        gray = cv2.cvtColor(band, cv2.COLOR_BGR2GRAY) if band.ndim == 3 else band
        results = []
        for parity in (0, 1):
            start = (parity - top) % 2  # first band row with global row parity ``parity``
            field = np.ascontiguousarray(gray[start::2])
            if field.shape[0] < 2:
                continue
            value = self._decode_field(field, top + start, h, w)
            if value is not None:
                results.append(value)
        if not results:
            return None
        if len(results) == 2 and results[0] != results[1]:
            return results[0] if is_newer(results[0], results[1]) else results[1]
        return results[0]

    def _geometry(self, h: int, w: int, first_row: int, n_rows_f: int) -> _FieldGeometry:
        """Sampling windows of every alignment candidate; depends only on the image size."""
        key = (h, w, first_row, n_rows_f)
        geo = self._geometry_cache.get(key)
        if geo is not None:
            return geo
        lay = self.layout
        edges = self._cell_edges_x(w)
        centres = (edges[:-1] + edges[1:]) / 2.0
        cell_w = edges[1] - edges[0]
        mid = (edges[0] + edges[-1]) / 2.0
        # horizontal alignment candidates: offset x scale about the code's middle
        dx_max = lay.search_dx_frac * w
        dxs = np.arange(-dx_max, dx_max + 1e-9, max(cell_w / 8.0, 0.5))
        scales = 1.0 + np.linspace(-lay.search_scale_rel, lay.search_scale_rel, 5)
        cx = (mid + (centres[None, None, :] - mid) * scales[None, :, None]) + dxs[:, None, None]
        cx = cx.reshape(-1, centres.size)  # (N, cells)
        half = np.broadcast_to(0.25 * cell_w * scales[None, :, None], (dxs.size, scales.size, 1))
        half = half.reshape(-1, 1)
        x0 = np.clip(np.rint(cx - half), 0, w).astype(np.intp)
        x1 = np.clip(np.rint(cx + half), 0, w).astype(np.intp)
        x1 = np.maximum(x1, x0 + 1).clip(max=w)
        inv_width = 1.0 / (x1 - x0)
        dy_max = lay.search_dy_frac * h
        dys = np.arange(-np.ceil(dy_max), np.ceil(dy_max) + 1, 1.0)
        rows = []
        for r in range(lay.rows):
            y_top = self._row_top_y(h, r)
            rh = lay.row_height_frac * h
            # the inner 60 % of the row, in field rows (image row first_row + 2 i = field row i)
            fa = np.ceil((y_top + 0.2 * rh + dys - first_row) / 2.0)
            fb = np.floor((y_top + 0.8 * rh + dys - first_row) / 2.0) + 1
            fa = np.clip(fa, 0, n_rows_f).astype(np.intp)
            fb = np.clip(fb, 0, n_rows_f).astype(np.intp)
            ok = fb > fa
            rows.append((fa[ok], fb[ok], 1.0 / (fb[ok] - fa[ok])))
        geo = _FieldGeometry(x0=x0, x1=x1, inv_width=inv_width, rows=rows)
        self._geometry_cache[key] = geo
        return geo

    def _decode_field(self, field: np.ndarray, first_row: int, h: int, w: int) -> int | None:
        """Decode one field: ``field`` row i is image row ``first_row + 2 i``."""
        lay = self.layout
        integral = cv2.integral(field, sdepth=cv2.CV_64F)
        geo = self._geometry(h, w, first_row, field.shape[0])
        bits_all = []
        for fa, fb, inv_rows in geo.rows:
            if fa.size == 0:
                return None
            # column sums over each candidate row window, then cell sums from them
            cols = (integral[fb] - integral[fa]) * inv_rows[:, None]  # (M, W + 1)
            means = (cols[:, geo.x1] - cols[:, geo.x0]) * geo.inv_width  # (M, N, cells)
            diff = means[..., 0::2] - means[..., 1::2]  # (M, N, bits)
            score = np.abs(diff).sum(axis=-1)
            m, n = np.unravel_index(int(np.argmax(score)), score.shape)
            d = diff[m, n]
            mag = np.sort(np.abs(d))
            median = 0.5 * float(mag[(mag.size - 1) // 2] + mag[mag.size // 2])
            if median < lay.min_contrast_levels or float(mag[0]) < 0.25 * median:
                return None
            bits_all.append(d > 0)
        return _from_bits(np.concatenate(bits_all))


@dataclass(frozen=True)
class _FieldGeometry:
    x0: np.ndarray  # (N, cells) left edge of each cell's sampling window, per x candidate
    x1: np.ndarray
    inv_width: np.ndarray
    rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]]  # per code row: fa, fb, 1/(fb-fa)


_DEFAULT = SeqCode()


def stamp(image: np.ndarray, seq: int, layout: SeqCodeLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """Stamp ``seq mod 2**16`` into ``image`` in place; see `SeqCode.stamp`."""
    return (SeqCode(layout) if layout is not DEFAULT_LAYOUT else _DEFAULT).stamp(image, seq)


def decode(image: np.ndarray, layout: SeqCodeLayout = DEFAULT_LAYOUT) -> int | None:
    """Read a stamped value or None; see `SeqCode.decode`."""
    return (SeqCode(layout) if layout is not DEFAULT_LAYOUT else _DEFAULT).decode(image)


__all__ = [
    "DEFAULT_LAYOUT",
    "SEQ_MODULUS",
    "SeqCode",
    "SeqCodeLayout",
    "crc8",
    "decode",
    "is_newer",
    "stamp",
    "unwrap",
]
