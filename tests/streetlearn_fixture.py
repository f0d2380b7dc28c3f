"""Write small StreetLearn-format area folders for tests (MATLAB structs via scipy.io.savemat)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.io


def routes_struct(yaw: np.ndarray, neighbors: list[list[int]], extra: dict[str, np.ndarray] | None = None,
                  oidx_offset: int = 0) -> np.ndarray:
    """A 1×N MATLAB struct array like the benchmark's ``routes`` (neighbours 1-based; panorama ids from the offset)."""
    extra = extra or {}
    names = ["gsv_yaw", "neighbor", "bearing", "oidx", *extra]
    n = len(yaw)
    arr = np.empty((1, n), dtype=[(k, "O") for k in names])
    for i in range(n):
        nb = np.asarray(neighbors[i], dtype=np.float64).reshape(-1, 1) + 1 if neighbors[i] else np.zeros((0, 0))
        arr[0, i]["gsv_yaw"] = np.array([[float(yaw[i])]])
        arr[0, i]["neighbor"] = nb
        arr[0, i]["bearing"] = np.zeros_like(nb)
        arr[0, i]["oidx"] = np.array([[float(i + oidx_offset)]])
        for k, v in extra.items():
            arr[0, i][k] = np.atleast_2d(np.asarray(v[i], dtype=np.float64))
    return arr


def write_area(folder: Path, yaw: np.ndarray, neighbors: list[list[int]], bsd: np.ndarray, cnn: np.ndarray,
               routes: np.ndarray, latlon: np.ndarray | None = None, net: str = "resnet18",
               threshold: int = 30, oidx_offset: int = 0) -> Path:
    """Write graph.mat, bsd_<net>.mat, test_routes_500.mat, test_turns_500_<t>.mat (and coords.csv)."""
    folder.mkdir(parents=True, exist_ok=True)
    scipy.io.savemat(folder / "graph.mat", {"routes": routes_struct(yaw, neighbors, oidx_offset=oidx_offset)})
    extra = {"BSDs": bsd, "CNNs": cnn, "dist_f": np.full(len(yaw), 12.5), "dist_b": np.full(len(yaw), 40.0)}
    scipy.io.savemat(folder / f"bsd_{net}.mat", {"routes": routes_struct(yaw, neighbors, extra, oidx_offset)})
    scipy.io.savemat(folder / "test_routes_500.mat", {"test_route": (np.asarray(routes) + 1).astype(np.float64)})
    h = np.asarray(yaw, dtype=float)[np.asarray(routes)]
    d = h[:, 1:] - h[:, :-1]
    d = np.where(d > 180, d - 360, d)
    d = np.where(d < -180, d + 360, d)
    scipy.io.savemat(folder / f"test_turns_500_{threshold}.mat",
                     {"test_turn": (np.abs(d) > threshold).astype(np.uint8)})
    if latlon is not None:
        with open(folder / "coords.csv", "w") as fh:
            for (lat, lon), y in zip(latlon, yaw):
                fh.write(f"{lat},{lon},{int(y)},test\n")
    return folder
