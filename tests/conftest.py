"""Test-session set-up: import motionkit before any test module imports mujoco.

motionkit picks MuJoCo's offscreen OpenGL backend (EGL) on a machine without a
display; MuJoCo reads that choice once, when it is first imported.
"""

import motionkit  # noqa: F401
