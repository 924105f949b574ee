"""field stage (see DESIGN.md)."""
