"""Export: PLY read/write (plyfile), crack tables, and later mesh and report.

Heavy libraries are imported inside the functions that need them.
"""

from damagemap.export.ply import load_polydata, read_ply, write_ply

__all__ = ["load_polydata", "read_ply", "write_ply"]
