"""Disturbance observers: external joint torques and base wrench."""
