"""Invertible tetrahedral FEM for many bodies in one arena.

Host-side pieces (meshes, materials, numpy reference step) import without Taichi. The arena
(``ModelBuilder``, ``Model``, ``State``, ``Control``) and the ``Solver`` import Taichi on first use;
call :func:`fem.backend.init` before building a model.
"""
