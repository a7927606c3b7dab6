"""Test-wide set-up.

Nothing to set for rendering: `import socnav_mj` selects a working offscreen backend (EGL, then
OSMesa) unless MUJOCO_GL is set, exactly as it does for a user.
"""
