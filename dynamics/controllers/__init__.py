"""Torque controllers τ(x; t) that also return their exact Jacobian A = ∂τ/∂x."""
