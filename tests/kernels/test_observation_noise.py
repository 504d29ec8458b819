"""kernels/observation.py's perturb_observation: the delay returns the observation of d steps ago, the bias is one
draw per episode inside its half-width, the white noise a fresh draw inside its own, and d(observed)/d(exact) = 1."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from conftest import assert_adjoints_match
from dbee.kernels.observation import perturb_observation

N, D = 64, 5


def buffers(device, delay_max: int, requires_grad: bool = False) -> dict:
    def z(shape, dtype=float):
        return wp.zeros(shape, dtype=dtype, device=device, requires_grad=requires_grad and dtype is float)

    return {"history": z((N, delay_max + 1, D)), "bias": z((N, D)), "delay": z(N, int), "observed": z((N, D))}


def launch(device, exact, restart, step, counter, white, bias_width, delay_max, out, seed=7):
    wp.launch(
        perturb_observation,
        dim=(N, D),
        inputs=[
            wp.array(exact, dtype=float, device=device), wp.array(restart, dtype=bool, device=device),
            wp.array(step, dtype=int, device=device), wp.array([counter], dtype=int, device=device),
            wp.array(white, dtype=float, device=device), wp.array(bias_width, dtype=float, device=device),
            seed, delay_max,
        ],
        outputs=[out["history"], out["bias"], out["delay"], out["observed"]],
        device=device,
    )  # fmt: skip
    return out["observed"].numpy().copy()  # a CPU array's numpy() is a view


def test_delay_returns_the_observation_of_d_steps_ago(device):
    delay_max, zeros = 2, np.zeros(D, np.float32)
    out = buffers(device, delay_max)
    frames = [np.full((N, D), 10.0 * k, np.float32) + np.arange(D, dtype=np.float32) for k in range(6)]
    seen = [launch(device, frames[0], np.ones(N, bool), np.zeros(N, np.int32), 0, zeros, zeros, delay_max, out)]
    for k in range(1, 6):
        seen.append(launch(device, frames[k], np.zeros(N, bool), np.full(N, k, np.int32), k, zeros, zeros,
                           delay_max, out))  # fmt: skip
    delay = out["delay"].numpy()
    assert set(delay) == {0, 1, 2}  # 64 worlds draw every delay in 0..2
    for k in range(6):
        expected = np.stack([frames[max(k - d, 0)][w] for w, d in enumerate(delay)])  # before the start: the first
        np.testing.assert_array_equal(seen[k], expected)


def test_bias_is_one_draw_per_episode_and_white_noise_a_fresh_one(device):
    exact = np.zeros((N, D), np.float32)
    white, bias_width = np.array([0.0, 0.0, 0.5, 0.0, 0.2], np.float32), np.array([0.3, 0.0, 0.0, 0.1, 0.0], np.float32)
    out = buffers(device, 0)
    first = launch(device, exact, np.ones(N, bool), np.zeros(N, np.int32), 3, white, bias_width, 0, out)
    bias = out["bias"].numpy().copy()
    assert np.all(np.abs(bias) <= bias_width + 1e-7) and np.all(bias[:, [1, 2, 4]] == 0.0)
    assert bias[:, 0].std() > 0.1  # spread over +-0.3: std 0.17 for a uniform draw
    later = launch(device, exact, np.zeros(N, bool), np.ones(N, np.int32), 4, white, bias_width, 0, out)
    np.testing.assert_array_equal(out["bias"].numpy(), bias)  # kept through the episode
    np.testing.assert_array_equal(later[:, [0, 1, 3]], bias[:, [0, 1, 3]])  # no white noise there
    for step in (first, later):
        assert np.all(np.abs(step[:, 2]) <= 0.5 + 1e-7) and np.all(np.abs(step[:, 4]) <= 0.2 + 1e-7)
    assert np.abs(first[:, 2] - later[:, 2]).max() > 0.1  # a new draw each step
    restarted = launch(device, exact, np.ones(N, bool), np.zeros(N, np.int32), 9, white, bias_width, 0, out)
    assert np.abs(out["bias"].numpy()[:, 0] - bias[:, 0]).max() > 0.05 and restarted.shape == (N, D)


def test_the_noise_passes_gradients_through_unchanged(device):
    rng = np.random.default_rng(0)
    requires = {"requires_grad": True}
    inputs = [
        wp.array(rng.normal(size=(N, D)).astype(np.float32), dtype=float, device=device, **requires),
        wp.ones(N, dtype=bool, device=device), wp.zeros(N, dtype=int, device=device),
        wp.zeros(1, dtype=int, device=device), wp.full(D, 0.1, dtype=float, device=device),
        wp.full(D, 0.05, dtype=float, device=device), 7, 0,
    ]  # fmt: skip
    out = buffers(device, 0, requires_grad=True)
    outputs = [out["history"], out["bias"], out["delay"], out["observed"]]
    assert_adjoints_match(perturb_observation, (N, D), inputs, outputs, {"exact": 1e-2}, ["observed"], device)


@pytest.mark.parametrize("bad", [-1, 11, 1.5])
def test_bad_delay_is_refused(bad):
    from dbee.observation import SensingNoise

    with pytest.raises(ValueError, match="delay_max"):
        SensingNoise(delay_max=bad)
