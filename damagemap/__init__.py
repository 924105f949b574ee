"""damagemap: photos of a concrete structure to a 3D map of its cracks, measured in millimetres.

Stages (each a sub-package or module, each a CLI verb of the same name):
``synth`` toy scenes with exact ground truth, ``sfm`` poses, ``segment`` STRNet masks,
``field`` ABM-Nerfacto, ``fusion`` dense semantic points, ``measure`` crack instances and
their length and width, ``export`` PLY / tables / mesh / report.

Conventions used everywhere (fixed once here and in :mod:`damagemap.cameras`):
metres inside; camera-to-world poses named ``world_from_camera`` in OpenGL axes (x right, y up,
z backwards, as in transforms.json); pixel coordinates continuous with the origin at the top-left
corner of the top-left pixel, so the centre of pixel (row i, column j) is (u, v) = (j + 0.5, i + 0.5).
Heavy libraries (open3d, pymeshlab, pycolmap, torch) are imported inside the functions that need
them so ``import damagemap`` stays fast.
"""

__version__ = "0.1.0"

from damagemap.errors import InputError  # noqa: E402

__all__ = ["InputError", "__version__"]
