"""Viewer: replay of mesh sequences with VTK (pyvista), interactive or offscreen."""
