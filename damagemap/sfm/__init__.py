"""Camera poses: from photos (pycolmap SfM + ArUco marker scale) or from files users already have.

- :func:`sfm` (``damagemap sfm IMAGES --out SCENE``): SIFT features, matching, mapping,
  undistortion, marker scale/up; writes transforms.json, images/, sparse.ply.
- :func:`import_cameras` (``damagemap import-cameras SRC --out SCENE``): COLMAP model (text or
  binary), Metashape cameras XML, nerfstudio transforms.json.
- :func:`pose_errors`: accuracy of recovered poses against true ones after similarity alignment.

Frames: everything written is damagemap's convention (camera-to-world, OpenGL axes, pixel-corner
origin; see :mod:`damagemap.cameras`). ``units`` is "m" only when the scale is known (markers,
a given scale, a scaled Metashape chunk); geo-referenced inputs are re-centred and the offset kept
as transforms.json ``"world_offset"``. pycolmap and OpenCV are imported inside functions only.
"""

from damagemap.sfm.accuracy import pose_errors, similarity_align
from damagemap.sfm.colmap_io import read_colmap_model, write_colmap_model
from damagemap.sfm.importers import import_cameras, read_cameras
from damagemap.sfm.metashape import read_metashape_xml, write_metashape_xml
from damagemap.sfm.nerfstudio import read_nerfstudio
from damagemap.sfm.poses import PoseSet, write_scene

__all__ = ["PoseSet", "import_cameras", "pose_errors", "read_cameras", "read_colmap_model", "read_metashape_xml",
           "read_nerfstudio", "similarity_align", "write_colmap_model", "write_metashape_xml", "write_scene"]
