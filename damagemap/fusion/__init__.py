"""fusion stage (see DESIGN.md)."""
