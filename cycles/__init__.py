"""Animation cycles and cycle libraries (pure numpy, no Taichi).

Not built yet: the cycles issue adds ``Cycle``, its readers and writers, stationary cycles, libraries and the
built-in character. The package exists so the four top-level packages install together.
"""
