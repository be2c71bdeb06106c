"""Grasping real objects with a multi-finger gripper, in SI (docs/grasping.md).

>>> from usba_ctrl.grasp import Gripper, Sphere, grasp, grasp_pressure
>>> g = grasp(10e3, Gripper(fingers=3, base_radius=0.1), Sphere(0.075), mu=0.3)   # doctest: +SKIP
>>> g.holding_force, g.max_contact_force                                          # doctest: +SKIP

The implementation lives in :mod:`usba_ctrl.contact.grasp` (one finger among rigid objects in
:mod:`usba_ctrl.contact.body`); this module is its public face.
"""

from .contact.body import Contact, ContactEquilibrium, contact_onset, solve_contact
from .contact.grasp import (
    ContactLimitError,
    Cylinder,
    Grasp,
    GraspPressure,
    Gripper,
    PullPoint,
    Sphere,
    grasp,
    grasp_from_point,
    grasp_path,
    grasp_pressure,
    pull_test,
    with_friction_and_without,
)
from .contact.objects import Disc, HalfPlane

__all__ = ["Sphere", "Cylinder", "Gripper", "Grasp", "GraspPressure", "PullPoint", "ContactLimitError", "grasp",
           "grasp_pressure", "grasp_path", "grasp_from_point", "pull_test", "with_friction_and_without", "Disc",
           "HalfPlane", "Contact", "ContactEquilibrium", "solve_contact", "contact_onset"]
