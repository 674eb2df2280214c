"""Sensor models over a pybullet client: a Kinect-like depth camera, three IR rangers,
and the dock detector stand-in.

Functions take the client id explicitly (no global connection) and a seeded
`numpy.random.Generator` for noise, so two worlds in one process never share state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil_sim.world.config import CameraConfig, DockConfig, IRConfig
from hil_sim.world.pybullet_import import pb

# Collision filter groups, set on every body: rays test only the world, never the
# robot's own body. Bit 2 is Bullet's own StaticFilter, so the robot takes bit 4.
WORLD_GROUP = 1
ROBOT_GROUP = 4


@dataclass(frozen=True)
class CameraPose:
    position: np.ndarray  # (3,) world frame
    axis: np.ndarray      # (3,) unit optical axis
    up: np.ndarray        # (3,) unit image-up vector
    right: np.ndarray     # (3,) unit image-right vector


def camera_pose(x: float, y: float, yaw: float, cfg: CameraConfig) -> CameraPose:
    pitch = math.radians(cfg.pitch_deg)
    c, s = math.cos(yaw), math.sin(yaw)
    position = np.array([x + cfg.mount_forward * c, y + cfg.mount_forward * s, cfg.mount_height])
    axis = np.array([math.cos(pitch) * c, math.cos(pitch) * s, math.sin(pitch)])
    up = np.array([-math.sin(pitch) * c, -math.sin(pitch) * s, math.cos(pitch)])
    right = np.array([s, -c, 0.0])  # axis x up, for a camera with no roll
    return CameraPose(position, axis, up, right)


def pixel_rays(cfg: CameraConfig, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Normalised image-plane coordinates (x right, y up) of pixel centres, z = 1 along the axis.

    Row 0 is the top of the image and column 0 its left edge, as a camera driver
    publishes them (REP 103: column 0 is the robot's left).
    """
    tan_h = math.tan(math.radians(cfg.hfov_deg) / 2.0)
    tan_v = tan_h * height / width
    xs = ((np.arange(width) + 0.5) / width * 2.0 - 1.0) * tan_h
    ys = (1.0 - (np.arange(height) + 0.5) / height * 2.0) * tan_v
    return xs, ys


def linearise_depth(zbuffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL z-buffer in [0, 1] to metric depth along the optical axis; background -> +inf."""
    z = zbuffer.astype(np.float64)
    depth = far * near / (far - (far - near) * z)
    depth[z >= 1.0 - 1e-7] = np.inf
    return depth


def render_true_depth(
    client: int, x: float, y: float, yaw: float, cfg: CameraConfig, width: int, height: int
) -> np.ndarray:
    """Noise-free depth along the optical axis in metres, +inf where nothing is within the far plane."""
    pose = camera_pose(x, y, yaw, cfg)
    view = pb.computeViewMatrix(
        cameraEyePosition=pose.position.tolist(),
        cameraTargetPosition=(pose.position + pose.axis).tolist(),
        cameraUpVector=pose.up.tolist(),
        physicsClientId=client,
    )
    vfov = math.degrees(2.0 * math.atan(math.tan(math.radians(cfg.hfov_deg) / 2.0) * height / width))
    proj = pb.computeProjectionMatrixFOV(
        fov=vfov, aspect=width / height, nearVal=cfg.near_plane, farVal=cfg.far_plane,
        physicsClientId=client,
    )
    _, _, _, zbuffer, _ = pb.getCameraImage(
        width, height, viewMatrix=view, projectionMatrix=proj,
        renderer=pb.ER_TINY_RENDERER, flags=pb.ER_NO_SEGMENTATION_MASK, physicsClientId=client,
    )
    return linearise_depth(np.reshape(zbuffer, (height, width)), cfg.near_plane, cfg.far_plane)


def apply_depth_model(true_depth: np.ndarray, cfg: CameraConfig, rng: np.random.Generator) -> np.ndarray:
    """What a Kinect reports: noise growing with z**2, random dropout, NaN outside [min, max]."""
    depth = true_depth.astype(np.float64, copy=True)
    noise = cfg.noise
    if noise.enabled:
        finite = np.isfinite(depth)
        sigma = noise.sigma_base + noise.sigma_quadratic * np.square(depth[finite])
        depth[finite] += rng.standard_normal(sigma.shape) * sigma
        if noise.dropout > 0.0:
            depth[rng.random(depth.shape) < noise.dropout] = np.nan
    with np.errstate(invalid="ignore"):
        depth[~((depth >= cfg.min_range) & (depth <= cfg.max_range))] = np.nan
    return depth.astype(np.float32)


def ir_rays(x: float, y: float, yaw: float, radius: float, cfg: IRConfig) -> tuple[np.ndarray, np.ndarray]:
    """Ray starts at the robot centre, ends max_range beyond the rim, per sensor."""
    bearings = yaw + np.radians(np.asarray(cfg.bearings_deg, dtype=np.float64))
    direction = np.stack([np.cos(bearings), np.sin(bearings), np.zeros(3)], axis=1)
    start = np.tile([x, y, cfg.mount_height], (3, 1))
    end = start + direction * (radius + cfg.max_range)
    return start, end


def read_ir(
    client: int, x: float, y: float, yaw: float, radius: float, cfg: IRConfig, rng: np.random.Generator
) -> np.ndarray:
    """Ranges from the sensor faces on the rim, REP 117: -inf closer than min, +inf no return."""
    start, end = ir_rays(x, y, yaw, radius, cfg)
    hits = pb.rayTestBatch(
        start.tolist(), end.tolist(), collisionFilterMask=WORLD_GROUP, physicsClientId=client
    )
    length = radius + cfg.max_range
    out = np.empty(3, dtype=np.float64)
    for k, hit in enumerate(hits):
        if hit[0] < 0:
            out[k] = np.inf
            continue
        distance = hit[2] * length - radius
        if cfg.noise_enabled:
            distance += rng.standard_normal() * (cfg.noise_sigma + cfg.noise_relative * max(distance, 0.0))
        if distance < cfg.min_range:
            out[k] = -np.inf
        elif distance > cfg.max_range:
            out[k] = np.inf
        else:
            out[k] = distance
    return out.astype(np.float32)


def detect_dock(
    client: int,
    robot_pose: tuple[float, float, float],
    dock_xy_yaw: tuple[float, float, float],
    dock_body: int,
    camera: CameraConfig,
    cfg: DockConfig,
    rng: np.random.Generator,
    dock_height: float,
) -> tuple[float, float, float] | None:
    """The dock's front-face pose in the robot frame (x forward, y left, yaw), or None unseen.

    Seen means: within detect_range of the camera, inside the horizontal field of view,
    and a clear line of sight from the camera to the dock face.
    """
    x, y, yaw = robot_pose
    dx_w, dy_w, dyaw_w = dock_xy_yaw
    pose = camera_pose(x, y, yaw, camera)
    target = np.array([dx_w, dy_w, dock_height * 0.5])
    offset = target - pose.position
    planar = math.hypot(offset[0], offset[1])
    if planar > cfg.detect_range:
        return None
    bearing = math.atan2(offset[1], offset[0]) - yaw
    bearing = math.atan2(math.sin(bearing), math.cos(bearing))
    if abs(bearing) > math.radians(camera.hfov_deg) / 2.0:
        return None
    # Stop the sight line 1 cm short of the face: a hit before that is an occluder.
    end = target - offset / max(np.linalg.norm(offset), 1e-9) * 0.01
    hit = pb.rayTest(pose.position.tolist(), end.tolist(), collisionFilterMask=WORLD_GROUP,
                     physicsClientId=client)[0]
    if hit[0] >= 0 and hit[0] != dock_body:
        return None
    c, s = math.cos(yaw), math.sin(yaw)
    rel_x = c * (dx_w - x) + s * (dy_w - y)
    rel_y = -s * (dx_w - x) + c * (dy_w - y)
    rel_yaw = math.atan2(math.sin(dyaw_w - yaw), math.cos(dyaw_w - yaw))
    if cfg.detect_noise_sigma > 0.0:
        rel_x, rel_y = (v + rng.standard_normal() * cfg.detect_noise_sigma for v in (rel_x, rel_y))
        rel_yaw += rng.standard_normal() * cfg.detect_noise_sigma
    return float(rel_x), float(rel_y), float(rel_yaw)
