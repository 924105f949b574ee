"""Toy scenes with exact ground truth: a box pier or a wall on a concrete ground, with cracks.

:func:`make_scene` builds an analytic world (an axis-aligned box standing on a square ground at
z = 0, metres, z up), draws cracks as 3D polylines lying exactly on the box's vertical faces (wavy
random walks on the developed faces, so one can run across a vertical edge onto the next face,
each with a smooth width profile that tapers at both ends), optionally lays ArUco markers flat on
the ground or the wall, and ray-casts every camera with vectorised analytic box/plane
intersections (rays from :class:`damagemap.cameras.Camera`). Each pixel gets a procedural
concrete colour evaluated on surface coordinates (consistent across views) with Lambertian
shading from a fixed sun, its exact z-depth (NaN on sky), and a crack probability equal to the
area fraction of the pixel covered by cracks, from ``supersample`` x ``supersample`` sub-rays
whose exact hit points are tested against the polylines and their local widths. The output is a
scene folder (transforms.json, images/, masks/, depth/, test/) plus gt.json with every crack's
polyline, widths, length, mean and max width and faces, and the markers' corners;
:func:`load_world` rebuilds the exact world from a gt.json so :func:`render_view` can give true
images, masks and depth for any other camera.
"""

from damagemap.synth.frames import enu_to_ecef, move_scene
from damagemap.synth.make import KINDS, ground_truth, load_world, make_scene, write_views
from damagemap.synth.render import View, World, render_view
from damagemap.synth.scenes import SceneSpec, build, cameras_for

__all__ = ["KINDS", "SceneSpec", "View", "World", "build", "cameras_for", "enu_to_ecef", "ground_truth", "load_world",
           "make_scene", "move_scene", "render_view", "write_views"]
