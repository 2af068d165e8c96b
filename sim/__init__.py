"""Robot-side and user-side simulation for teleop-intent (PyBullet, headless)."""
