"""Landmark proposals: Edge Boxes on an edge map, panoramic sections, vanishing point.

Edge maps
---------
With a structured-forest model file (``model.yml.gz``, OpenCV's
``createStructuredEdgeDetection``) the edges are Dollár & Zitnick's learned
edges with non-maximum suppression, as in the seed. That model does not ship
(see ``../shared/data/models/SOURCES.md``), so by default the edge map is the
Sobel gradient magnitude of the blurred grey image, normalised to [0, 1], with
the orientation from the second derivatives of the smoothed edge map (the
formula OpenCV's ``computeOrientation`` uses), thinned by a simple 4-direction
non-maximum suppression. Gradient edges respond to every intensity step,
including texture, shadows and noise, with no learned notion of object
boundaries, so Edge Boxes' scores are less selective and proposals favour
high-contrast texture; the API path and the section logic are the same.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from maps.errors import DataError

_MAX_VP_LINES = 60
MIN_IMAGE_SIDE = 32  # a section is half the width: below 16 px no proposal fits


def read_image(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a colour image (BGR uint8); :class:`DataError` naming the file if it is missing or unreadable."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: image not found")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None or img.size == 0:
        raise DataError(f"{path}: not a readable image")
    return img


def check_image(image: np.ndarray, name: str = "image") -> np.ndarray:
    """Validate an (H, W, 3) uint8 image big enough to hold three sections."""
    image = np.asarray(image)
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.ndim != 3 or image.shape[2] != 3:
        raise DataError(f"{name}: expected an (H, W, 3) colour image, got shape {image.shape}")
    h, w = image.shape[:2]
    if min(h, w) < MIN_IMAGE_SIDE:
        raise DataError(f"{name}: image {w}x{h} is smaller than a section allows "
                        f"(need at least {MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE} px)")
    if image.dtype != np.uint8:
        image = np.clip(image, 0, 255).astype(np.uint8)
    return image


def gradient_edges(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edge magnitude in [0, 1] and orientation in [0, π) from image gradients (float32)."""
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32) / 255.0
    gray = cv2.GaussianBlur(gray, (0, 0), 1.0)
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    mag = cv2.magnitude(gx, gy)
    top = float(np.percentile(mag, 99.5))
    edges = np.clip(mag / top, 0.0, 1.0).astype(np.float32) if top > 0 else np.zeros_like(mag)
    orient = _orientation(edges)
    return _edge_nms(edges, orient), orient


def _edge_nms(edges: np.ndarray, orient: np.ndarray) -> np.ndarray:
    """Keep pixels that are maxima across the edge (along the normal ``orient``, 4 directions).

    Thin edges matter twice: Edge Boxes' grouping is ~10x faster on them and
    its scores (edges wholly inside a box) are less biased towards texture.
    """
    q = np.round(orient / (np.pi / 4)).astype(np.int64) % 4
    h, w = edges.shape
    pad = np.pad(edges, 1)
    keep = np.zeros(edges.shape, dtype=bool)
    for k, (dy, dx) in enumerate(((0, 1), (1, 1), (1, 0), (1, -1))):  # normal at 0, 45, 90, 135 degrees
        ahead = pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
        behind = pad[1 - dy:1 - dy + h, 1 - dx:1 - dx + w]
        keep |= (q == k) & (edges >= ahead) & (edges >= behind)
    return np.where(keep, edges, 0.0).astype(np.float32)


def _orientation(edges: np.ndarray) -> np.ndarray:
    smooth = cv2.GaussianBlur(edges, (0, 0), 2.0)
    ox = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3)
    oy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3)
    oxx = cv2.Sobel(ox, cv2.CV_32F, 1, 0, ksize=3)
    oyy = cv2.Sobel(oy, cv2.CV_32F, 0, 1, ksize=3)
    oxy = cv2.Sobel(ox, cv2.CV_32F, 0, 1, ksize=3)
    return np.mod(np.arctan(oyy * np.sign(-oxy) / (oxx + 1e-5)), np.pi).astype(np.float32)


class EdgeBoxProposer:
    """Edge Boxes (``cv2.ximgproc``) with a structured-edge model or the gradient fallback.

    Parameters
    ----------
    max_boxes
        Candidates asked of Edge Boxes, before the section filter.
    edge_model
        Optional path of OpenCV's structured-forest model (``model.yml.gz``).
    min_box_area, max_aspect_ratio
        Edge Boxes settings; the area is a fraction of the image area, so the
        same setting suits 160×120 and 960×540 images.
    """

    def __init__(self, max_boxes: int = 300, edge_model: str | os.PathLike[str] | None = None,
                 min_box_area: float = 0.01, max_aspect_ratio: float = 3.0) -> None:
        if not hasattr(cv2, "ximgproc"):
            raise DataError("cv2.ximgproc is missing: install opencv-contrib-python-headless "
                            "(and uninstall opencv-python-headless, which shadows it)")
        self.max_boxes = int(max_boxes)
        self.min_box_area = float(min_box_area)
        self.max_aspect_ratio = float(max_aspect_ratio)
        self.edge_model = None if edge_model is None else str(edge_model)
        self._sed = None
        if edge_model is not None:
            if not Path(edge_model).is_file():
                raise DataError(f"{edge_model}: structured-edge model file not found")
            try:
                self._sed = cv2.ximgproc.createStructuredEdgeDetection(str(edge_model))
            except cv2.error as exc:
                raise DataError(f"{edge_model}: not a structured-edge model ({str(exc).strip()[:200]})") from exc

    def edges(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(edge map, orientation map), float32."""
        if self._sed is None:
            return gradient_edges(image)
        rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0
        edges = self._sed.detectEdges(rgb)
        orient = self._sed.computeOrientation(edges)
        return self._sed.edgesNms(edges, orient), orient

    def propose(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Boxes ``(K, 4)`` int32 ``x, y, w, h`` in descending score order, and their scores."""
        edges, orient = self.edges(image)
        eb = cv2.ximgproc.createEdgeBoxes()
        eb.setMaxBoxes(self.max_boxes)
        eb.setMinBoxArea(self.min_box_area * image.shape[0] * image.shape[1])
        eb.setMaxAspectRatio(self.max_aspect_ratio)
        boxes, scores = eb.getBoundingBoxes(edges, orient)
        boxes = np.asarray(boxes, dtype=np.int32).reshape(-1, 4)
        scores = np.asarray(scores, dtype=np.float32).reshape(-1)
        order = np.argsort(-scores, kind="stable")
        return boxes[order], scores[order]


def vanishing_point_x(image: np.ndarray) -> float | None:
    """Column of the dominant vanishing point, or ``None`` when too few oblique lines are found.

    Oblique line segments (Hough on Canny edges, 15°–75° from horizontal) are
    intersected pairwise; the median column of the intersections inside the
    image is a robust estimate for corridors and streets.
    """
    h, w = image.shape[:2]
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    edges = cv2.Canny(gray, 50, 150)
    lines = cv2.HoughLinesP(edges, 1, np.pi / 180, threshold=max(10, min(h, w) // 6),
                            minLineLength=max(8, min(h, w) // 8), maxLineGap=3)
    if lines is None:
        return None
    seg = lines.reshape(-1, 4).astype(np.float64)
    dx, dy = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
    ang = np.degrees(np.abs(np.arctan2(dy, dx))) % 180
    ang = np.minimum(ang, 180 - ang)
    seg, dx, dy = seg[(ang > 15) & (ang < 75)], dx[(ang > 15) & (ang < 75)], dy[(ang > 15) & (ang < 75)]
    if len(seg) < 2:
        return None
    longest = np.argsort(-np.hypot(dx, dy))[:_MAX_VP_LINES]  # pairs grow quadratically: keep the longest
    seg, dx, dy = seg[longest], dx[longest], dy[longest]
    # line i: p_i + t d_i; solve pairwise in closed form (cross products)
    i, j = np.triu_indices(len(seg), 1)
    den = dx[i] * dy[j] - dy[i] * dx[j]
    ok = np.abs(den) > 1e-6
    i, j, den = i[ok], j[ok], den[ok]
    t = ((seg[j, 0] - seg[i, 0]) * dy[j] - (seg[j, 1] - seg[i, 1]) * dx[j]) / den
    x = seg[i, 0] + t * dx[i]
    y = seg[i, 1] + t * dy[i]
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    if inside.sum() < 1:
        return None
    return float(np.median(x[inside]))


def section_bounds(width: int, centre_x: float | None = None) -> np.ndarray:
    """Three vertical sections (left, centre, right), each half the width, overlapping by 50 %.

    The centre section is centred on ``centre_x`` (default: the image centre),
    clamped so that it lies inside the image; the left and right sections
    abut it at its centre and are clipped at the image border.

    Returns
    -------
    numpy.ndarray
        (3, 2) float64 ``[x0, x1)`` per section.
    """
    half = width / 2.0
    cx = width / 2.0 if centre_x is None else float(np.clip(centre_x, width / 4.0, 3.0 * width / 4.0))
    b = np.array([[cx - half, cx], [cx - half / 2, cx + half / 2], [cx, cx + half]])
    return np.clip(b, 0.0, float(width))


def boxes_in_sections(boxes: np.ndarray, bounds: np.ndarray, counts: tuple[int, ...]) -> list[np.ndarray]:
    """Indices of the top ``counts[s]`` boxes lying wholly inside section ``s`` (boxes in score order)."""
    x0 = boxes[:, 0].astype(np.float64)
    x1 = x0 + boxes[:, 2]
    out = []
    for (lo, hi), k in zip(bounds, counts):
        inside = np.flatnonzero((x0 >= lo) & (x1 <= hi))
        out.append(inside[:k])
    return out
