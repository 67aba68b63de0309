"""Lifted and grounded skills, the four task-axis controllers, null-space projection."""
