"""Kinematic colliders and contact applied to the fem arena.

Planned by the architecture: boxes, spheres, capsules and triangle meshes with keyed transforms, character
proxies with a python-fcl broadphase, and two-way inter-character contact. Implemented so far: the static
ground plane with Coulomb friction.
"""

from .plane import ColliderPlane

__all__ = ["ColliderPlane"]
