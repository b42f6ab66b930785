"""Mechanics and planning of tilting (paper, Sec. "Mechanics and Planning of Tilting").

Pure computation on the planar model: ``objects`` (catalogue), ``geometry`` (contacts from
(theta, delta)), ``force_closure`` (the LP and its margin), ``maps`` (fast exact maps),
``planning`` (secure straight tilt paths), ``modes`` (initial tilting modes), ``mobility``
(kinematic restraint at the target), ``plan_report`` (all of it in one call), ``plot``
(the planning figure). See docs/planning.md.
"""
