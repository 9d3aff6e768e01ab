"""Relocalization: where a frame is in the map when tracking has lost it and no odometry bridges the gap.

The frame is described like a keyframe; the keyframes most like it in appearance (global
descriptor) are verified geometrically (``slam.place_recognition``); the first that passes
gives the frame's pose relative to that keyframe, hence in the world.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from slam.keyframes import Keyframe
from slam.place_recognition import Match, PlaceRecognizer


class Relocalizer:
    """Matches a query (described as a keyframe) against all keyframes, most similar first."""

    def __init__(self, recognizer: PlaceRecognizer, candidates: int = 5, min_similarity: float = 0.3) -> None:
        self.recognizer = recognizer
        self.candidates = candidates
        self.min_similarity = min_similarity

    def locate(
        self, query: Keyframe, keyframes: Sequence[Keyframe], T_world: dict[int, npt.NDArray[np.float64]]
    ) -> tuple[npt.NDArray[np.float64], Match] | None:
        """(T_world_query, the match) from the best verified keyframe; None when none verifies."""
        for sim, kf in self.recognizer.rank(query, keyframes)[: self.candidates]:
            if sim < self.min_similarity:
                break
            m = self.recognizer.verify(kf, query)
            if isinstance(m, Match):
                return T_world[kf.id] @ m.T_i_j, m
        return None
