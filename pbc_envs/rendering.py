"""Top-down pygame rendering of one or several robots, their paths, targets and a reference path.

Works headless for ``render_mode="rgb_array"`` (no display is opened); ``"human"`` opens a window.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from gymnasium.error import DependencyNotInstalled
from numpy.typing import ArrayLike, NDArray

SCREEN_SIZE = 500
ROBOT_COLORS = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
]


class Renderer:
    """Draws frames of the plane ``[-extent, extent]²`` centred on the first robot's target region.

    The pygame module, window, clock and drawing surface are not picklable: they are created on the first
    :meth:`draw` after construction or unpickling and dropped by ``__getstate__``, so an env that has rendered can
    still be copied (``copy.deepcopy``) and pickled; the copy opens its own surface (or window) when it draws.
    """

    _UNPICKLABLE = ("pygame", "window", "clock", "surface")

    def __init__(self, render_mode: str, extent: float, fps: int) -> None:
        self.render_mode = render_mode
        self.extent = extent
        self.fps = fps
        self.pygame: Any = None
        self.window: Any = None
        self.clock: Any = None
        self.surface: Any = None
        self._start()

    def _start(self) -> None:
        """Import and initialize pygame and create the surface (and the window in ``"human"`` mode)."""
        try:
            if self.render_mode != "human":
                os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
            import pygame
        except ImportError as error:  # pragma: no cover - exercised only without the extra
            raise DependencyNotInstalled('pygame is not installed, run `pip install "pbc-envs[render]"`') from error
        self.pygame = pygame
        pygame.init()
        if self.render_mode == "human":
            pygame.display.init()
            self.window = pygame.display.set_mode((SCREEN_SIZE, SCREEN_SIZE))
            self.clock = pygame.time.Clock()
        self.surface = pygame.Surface((SCREEN_SIZE, SCREEN_SIZE))

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for name in self._UNPICKLABLE:
            state[name] = None
        return state

    def _to_pixels(self, points: ArrayLike) -> NDArray:
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        scale = SCREEN_SIZE / (2.0 * self.extent)
        pixels = np.empty_like(points)
        pixels[:, 0] = (points[:, 0] + self.extent) * scale
        pixels[:, 1] = (self.extent - points[:, 1]) * scale
        return np.clip(pixels, -10 * SCREEN_SIZE, 10 * SCREEN_SIZE)

    def draw(
        self,
        poses: NDArray,
        paths: list[NDArray],
        targets: NDArray | None = None,
        reference_path: NDArray | None = None,
        time: float = 0.0,
        bodies: NDArray | None = None,
        obstacles: NDArray | None = None,
    ) -> NDArray[np.uint8] | None:
        """Draw robots at ``poses`` (n, 3), their ``paths``, ``targets`` poses (n, 3) and a reference path; with
        ``bodies`` (n,) each robot's disc of that radius (m) as an outline, with ``obstacles`` (k, 3) the discs
        ``(x, y, radius)`` filled grey."""
        if self.surface is None:  # after unpickling or copying
            self._start()
        pygame = self.pygame
        surface = self.surface
        surface.fill((255, 255, 255))
        axes = self._to_pixels([[-self.extent, 0], [self.extent, 0], [0, -self.extent], [0, self.extent]])
        pygame.draw.line(surface, (220, 220, 220), axes[0], axes[1])
        pygame.draw.line(surface, (220, 220, 220), axes[2], axes[3])
        if reference_path is not None and len(reference_path) > 1:
            pygame.draw.lines(surface, (160, 160, 160), False, self._to_pixels(reference_path).tolist(), 2)
        scale = SCREEN_SIZE / (2 * self.extent)
        if obstacles is not None:
            for x, y, size in np.asarray(obstacles, dtype=np.float64).reshape(-1, 3):
                pygame.draw.circle(surface, (150, 150, 150), self._to_pixels([x, y])[0], max(1, int(size * scale)))
        radius = max(4, int(0.15 * SCREEN_SIZE / (2 * self.extent)))
        for index, pose in enumerate(np.asarray(poses)):
            color = ROBOT_COLORS[index % len(ROBOT_COLORS)]
            if len(paths) > index and len(paths[index]) > 1:
                pygame.draw.lines(surface, color, False, self._to_pixels(paths[index]).tolist(), 1)
            if targets is not None and index < len(targets):
                target = self._to_pixels(targets[index][:2])[0]
                pygame.draw.circle(surface, color, target, radius, 1)
            center = self._to_pixels(pose[:2])[0]
            nose = self._to_pixels(pose[:2] + 0.3 * np.array([np.cos(pose[2]), np.sin(pose[2])]))[0]
            pygame.draw.circle(surface, color, center, radius)
            if bodies is not None and index < len(bodies):
                pygame.draw.circle(surface, color, center, max(radius, int(bodies[index] * scale)), 2)
            pygame.draw.line(surface, (0, 0, 0), center, nose, 2)
        if self.render_mode == "human":
            self.window.blit(surface, (0, 0))
            pygame.event.pump()
            pygame.display.flip()
            self.clock.tick(self.fps)
            return None
        return np.transpose(np.array(pygame.surfarray.pixels3d(surface)), axes=(1, 0, 2)).copy()

    def close(self) -> None:
        if self.window is not None:
            self.pygame.display.quit()
            self.window = None


class PathBuffer:
    """The drawn paths of ``n`` robots: (x, y) points appended per step into an array grown in chunks.

    The envs keep one only when they render (``render_mode`` is not None), so an unrendered episode stores nothing.
    """

    CHUNK = 1024

    def __init__(self, n_paths: int) -> None:
        self._points = np.empty((self.CHUNK, n_paths, 2))
        self._length = 0

    def reset(self, points: NDArray) -> None:
        """Start every path at ``points`` (n, 2)."""
        self._length = 0
        self.append(points)

    def append(self, points: NDArray) -> None:
        """Append one point (n, 2) to every path."""
        if self._length == self._points.shape[0]:
            grown = np.empty((self._length + self.CHUNK,) + self._points.shape[1:])
            grown[: self._length] = self._points[: self._length]
            self._points = grown
        self._points[self._length] = points
        self._length += 1

    def paths(self) -> list[NDArray]:
        """One (length, 2) array per robot."""
        return [self._points[: self._length, index] for index in range(self._points.shape[1])]
