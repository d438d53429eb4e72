"""The 3D view's scene: the base, the platform and its ghost, the links with their force arrows
and labels, the joints and the status label (geometry from :mod:`server.viewer.scene`)."""
from __future__ import annotations

import math

import numpy as np
import viser

from . import scene as sc
from .frames import _BASE_RGB, _GHOST_OPACITY, _GHOST_RGB, _JOINT_RGB


class SceneBuilder:
    """Builds the scene's nodes into ``self._h`` (a part of :class:`server.viewer.Viewer`)."""

    @staticmethod
    def _add_joints(scene, parent: str, letter: str, points: np.ndarray, lift_m: float) -> list:
        """Joints `letter`1-6 (numbered as in the paper) as spheres with labels, under `parent`;
        points (6, 3) cm in the parent's frame."""
        labels = sc.joint_label_positions(points, lift_m)
        joints = []
        for i in range(6):
            name = f"{letter}{i + 1}"
            sphere = scene.add_icosphere(f"{parent}/joints/{name}", radius=sc.JOINT_RADIUS_M,
                                         color=_JOINT_RGB, position=points[i] * sc.SCENE_M_PER_CM)
            label = scene.add_label(f"{parent}/joint_labels/{name}", name, position=labels[i],
                                    anchor="center-center")
            joints.append((sphere, label))
        return joints

    def _build_scene(self, server: viser.ViserServer) -> None:
        s = sc.SCENE_M_PER_CM
        g = self._geom
        links = self._cfg.links
        scene = server.scene
        h = self._h
        # The status label floats above the highest level pose; the camera keeps it in view too.
        top = sc.platform_height_range(g, links.min_length_cm, links.max_length_cm)[1] * s + 0.25
        points = np.vstack([sc.scene_points(g, links.min_length_cm, links.max_length_cm), [[0.0, 0.0, top]]])
        fit = sc.fit_camera(points)
        server.initial_camera.fov = fit.fov_rad
        server.initial_camera.position = fit.position
        server.initial_camera.look_at = fit.look_at
        scene.set_up_direction("+z")
        h["camera"] = fit

        h["base"] = scene.add_frame("/base", show_axes=True, axes_length=0.25, axes_radius=0.006)
        v, f = sc.plate_mesh(g.B, -sc.BASE_THICKNESS_M, 0.0)
        h["base_plate"] = scene.add_mesh_simple("/base/plate", v, f, color=_BASE_RGB,
                                                side="double", flat_shading=True)
        h["base_ring"] = scene.add_line_segments("/base/ring", sc.ring_segments(g.base_radius, 0.0),
                                                 _BASE_RGB, thickness=0.004)
        h["base_joints"] = self._add_joints(scene, "/base", "B", g.B, lift_m=0.0)

        q0 = np.array([0.0, 0.0, 0.5 * (links.min_length_cm + links.max_length_cm), 0.0, 0.0, 0.0])
        idle = sc.state_style("idle")
        h["platform"] = scene.add_frame("/platform", show_axes=True, axes_length=0.2,
                                        axes_radius=0.005, position=q0[:3] * s)
        v, f = sc.plate_mesh(g.P, 0.0, sc.PLATFORM_THICKNESS_M)
        h["platform_plate"] = scene.add_mesh_simple("/platform/plate", v, f, color=idle.platform_rgb,
                                                    side="double", flat_shading=True)
        h["platform_ring"] = scene.add_line_segments(
            "/platform/ring", sc.ring_segments(g.platform_radius, sc.PLATFORM_THICKNESS_M),
            _BASE_RGB, thickness=0.004)
        h["platform_joints"] = self._add_joints(scene, "/platform", "P", g.P, lift_m=0.04)

        h["ghost"] = scene.add_frame("/ghost", show_axes=False, visible=False, position=q0[:3] * s)
        h["ghost_plate"] = scene.add_mesh_simple("/ghost/plate", v, f, color=_GHOST_RGB,
                                                 opacity=_GHOST_OPACITY, side="double",
                                                 cast_shadow=False, receive_shadow=False)

        self._build_links(scene, sc.platform_joints_in_base(g, q0))
        h["status_label"] = scene.add_label("/status", "state: (no telemetry yet)",
                                            position=(0.0, 0.0, top), anchor="bottom-center",
                                            font_screen_scale=1.2)

    def _build_links(self, scene, p_world: np.ndarray) -> None:
        """The links, their force arrows and labels, at the platform joints p_world (6, 3) cm."""
        g = self._geom
        h = self._h
        # The six links are one batched mesh of six cylinder instances: one message per frame
        # for their poses instead of eighteen.
        cv, cf = sc.unit_cylinder_mesh()
        positions, wxyzs, scales = sc.link_instances(g.B, p_world)
        h["links"] = scene.add_batched_meshes_simple(
            "/links", cv, cf, batched_wxyzs=wxyzs, batched_positions=positions,
            batched_scales=scales, batched_colors=np.tile(sc.MARGIN_GREEN_RGB, (6, 1)).astype(np.uint8),
            lod="off", flat_shading=False)
        scene.add_frame("/forces", show_axes=False)
        scene.add_frame("/force_labels", show_axes=False)
        h["arrows"], h["force_labels"] = [], []
        labels = sc.force_label_positions(g.B, p_world)
        for i in range(6):
            h["arrows"].append(scene.add_arrows(
                f"/forces/f{i + 1}", np.zeros((1, 2, 3)), np.array([sc.COMPRESSION_RGB], dtype=np.uint8),
                shaft_radius=sc.ARROW_SHAFT_RADIUS_M, head_radius=sc.ARROW_HEAD_RADIUS_M,
                head_length=0.0, visible=False))
            h["force_labels"].append(scene.add_label(
                f"/force_labels/f{i + 1}", sc.force_label(i + 1, math.nan), anchor="center-left",
                position=labels[i]))
