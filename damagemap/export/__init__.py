"""Export: PLY read/write (plyfile), crack tables, and later mesh and report.

Heavy libraries are imported inside the functions that need them.
"""

from damagemap.export.mesh import MeshSummary, make_mesh
from damagemap.export.ply import load_polydata, read_ply, write_ply
from damagemap.export.report import write_report
from damagemap.export.view import render, view

__all__ = ["MeshSummary", "load_polydata", "make_mesh", "read_ply", "render", "view", "write_ply", "write_report"]
