"""Episode bookkeeping on the device: per-episode reward sums and totals over finished episodes. Pure Warp.

``totals`` columns (``TOTALS`` names them in dbee.tasks.stair): episodes, goal, collision, out of bounds,
timeout (all of them), non-finite, asymmetric contact (the timeouts with the terrain under the two wheels at
different heights: kernels/contact.py::asymmetric_contact), energy [J], length [steps], energy of
successful episodes [J], length of successful episodes [steps], then the per-episode sum of each reward term.
"""

import warp as wp
from dbee.kernels.reward import COLLISION, GOAL, NON_FINITE, OUT_OF_BOUNDS, TERM_COUNT, TIMEOUT

TOTALS_HEAD = 11


@wp.kernel
def accumulate_episodes(
    terms: wp.array2d(dtype=float),
    weights: wp.array(dtype=float),
    done: wp.array(dtype=bool),
    reason: wp.array(dtype=int),
    episode_step: wp.array(dtype=int),
    energy: wp.array(dtype=float),
    asymmetric: wp.array(dtype=int),
    level: wp.array(dtype=int),
    # outputs
    episode_sums: wp.array2d(dtype=float),
    totals: wp.array(dtype=float),
    level_totals: wp.array2d(dtype=float),
    last_reason: wp.array(dtype=int),
    last_energy: wp.array(dtype=float),
    last_length: wp.array(dtype=int),
    last_asymmetric: wp.array(dtype=int),
):
    """Add this step's weighted terms to ``episode_sums`` (world_count, 7); for worlds that are ``done``,
        add their episode to ``totals`` and to ``level_totals[level]`` (episodes, successes, energy [J]),
        keep its end in ``last_*`` (reason, energy [J], length [steps], ``asymmetric``: 1 for a timeout with the wheels
    on terrain of different heights) and clear its sums. One thread per world."""
    w = wp.tid()
    for i in range(TERM_COUNT):
        episode_sums[w, i] = episode_sums[w, i] + weights[i] * terms[w, i]
    if not done[w]:
        return
    why = reason[w]
    e = energy[w]
    n = float(episode_step[w])
    wp.atomic_add(totals, 0, 1.0)
    if why == GOAL:
        wp.atomic_add(totals, 1, 1.0)
        wp.atomic_add(totals, 9, e)
        wp.atomic_add(totals, 10, n)
    elif why == COLLISION:
        wp.atomic_add(totals, 2, 1.0)
    elif why == OUT_OF_BOUNDS:
        wp.atomic_add(totals, 3, 1.0)
    elif why == TIMEOUT:
        wp.atomic_add(totals, 4, 1.0)
        if asymmetric[w] != 0:
            wp.atomic_add(totals, 6, 1.0)
    elif why == NON_FINITE:
        wp.atomic_add(totals, 5, 1.0)
    if why != NON_FINITE:
        wp.atomic_add(totals, 7, e)
    wp.atomic_add(totals, 8, n)
    for i in range(TERM_COUNT):
        wp.atomic_add(totals, TOTALS_HEAD + i, episode_sums[w, i])
        episode_sums[w, i] = 0.0
    lv = level[w]
    wp.atomic_add(level_totals, lv, 0, 1.0)
    if why == GOAL:
        wp.atomic_add(level_totals, lv, 1, 1.0)
    if why != NON_FINITE:
        wp.atomic_add(level_totals, lv, 2, e)
    last_reason[w] = why
    last_energy[w] = e
    last_length[w] = episode_step[w]
    last_asymmetric[w] = asymmetric[w]


@wp.kernel
def store_action(
    action: wp.array2d(dtype=float),
    restart: wp.array(dtype=bool),
    # outputs
    previous_action: wp.array2d(dtype=float),
):
    """The previous-action observation (world_count, 6): this step's action, zero in restarted worlds."""
    w, i = wp.tid()
    value = wp.clamp(action[w, i], -1.0, 1.0)
    if restart[w]:
        value = 0.0
    previous_action[w, i] = value
