"""Invertible tetrahedral FEM for many bodies in one arena.

Modules, host side (numpy, no Taichi): ``mesh`` (TetMesh), ``mesh_io``, ``generators``, ``materials``, ``svd``,
``reference`` (the float64 twin of the step), ``rest_state``, ``laplace``. Taichi side: ``backend`` (the only
module that calls ``ti.init``), ``model`` (ModelBuilder, Model, State, Control), ``solver`` and the
``*_kernels`` modules. Call :func:`fem.backend.init` before building a model.
"""
