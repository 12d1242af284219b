"""One frames module and one angle convention, (-pi, pi], for numpy, torch and the kernels."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ontrack.geometry import _numba_kernels, frames

EDGES = [-3 * math.pi, -math.pi, -math.pi + 1e-12, 0.0, math.pi, 3 * math.pi, 7.5, -7.5]


def _reference(angle: float) -> float:
    """(-pi, pi] by repeated whole turns (no modulo), an independent oracle."""
    while angle > math.pi:
        angle -= 2 * math.pi
    while angle <= -math.pi:
        angle += 2 * math.pi
    return angle


@pytest.mark.parametrize("angle", EDGES)
def test_wrap_convention_everywhere(angle: float) -> None:
    expected = _reference(angle)
    got_numpy = float(frames.wrap_angle(np.array(angle)))
    got_torch = float(frames.wrap_angle(torch.tensor(angle, dtype=torch.float64)))
    got_kernel = float(_numba_kernels._wrap(angle))
    for got in (got_numpy, got_torch, got_kernel):
        assert -math.pi < got <= math.pi
        assert got == pytest.approx(expected, abs=1e-9)
    assert frames.wrap_angle(np.array(-math.pi)) == math.pi


def test_wrap_gradient_is_one() -> None:
    angle = torch.tensor([-7.0, -1.0, 2.0, 9.0], dtype=torch.float64, requires_grad=True)
    frames.wrap_angle(angle).sum().backward()
    assert angle.grad is not None and torch.equal(angle.grad, torch.ones(4, dtype=torch.float64))


def test_frames_by_hand_and_round_trip() -> None:
    origin = np.array([[10.0, -2.0]])
    yaw = np.array([math.pi / 2])  # the agent faces +y
    ahead = np.array([[[1.0, 0.0], [0.0, 1.0]]])  # 1 m ahead, 1 m to the left
    world = frames.to_world(ahead, origin, yaw)
    np.testing.assert_allclose(world, [[[10.0, -1.0], [9.0, -2.0]]], atol=1e-12)
    np.testing.assert_allclose(frames.to_agent(world, origin, yaw), ahead, atol=1e-12)
    back = frames.to_agent(torch.as_tensor(world), torch.as_tensor(origin), torch.as_tensor(yaw))
    torch.testing.assert_close(back, torch.as_tensor(ahead))
    np.testing.assert_allclose(
        frames.rotate(np.array([0.0, 3.0]), math.pi / 2), [3.0, 0.0], atol=1e-12
    )
    rotation, translation = frames.agent_frame_transform(
        torch.as_tensor(origin), torch.as_tensor(yaw)
    )
    matrix = (rotation[0] @ torch.as_tensor(world)[0].T).T + translation[0]
    torch.testing.assert_close(matrix, torch.as_tensor(ahead[0]))


def test_public_names_are_the_frames_module() -> None:
    from ontrack.data import samples
    from ontrack.maps import agent_frame_transform, wrap_angle

    assert samples.to_world is frames.to_world and samples.to_agent is frames.to_agent
    assert wrap_angle is frames.wrap_angle and agent_frame_transform is frames.agent_frame_transform
