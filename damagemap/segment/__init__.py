"""segment stage (see DESIGN.md)."""
