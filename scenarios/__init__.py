"""Runnable experiments: the pickup scenario (proactive vs reactive tele-operation).

Importing the package registers the Gymnasium environment ``TeleopPickup-v0``
(:mod:`scenarios.env`), so ``gymnasium.make("scenarios:TeleopPickup-v0")`` works; the
environment's own module (torch, PyBullet) loads only when one is made.
"""


def _register_env() -> None:
    try:
        import gymnasium
    except ImportError:  # the environment is optional: the scenario runs without Gymnasium
        return
    if "TeleopPickup-v0" not in gymnasium.registry:  # (a reload must not register it twice)
        gymnasium.register(id="TeleopPickup-v0", entry_point="scenarios.env:TeleopPickupEnv")


_register_env()
