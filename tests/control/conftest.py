import pybullet as p
import pytest

from control.kinematics import TiagoKinematics


@pytest.fixture(scope="session")
def kin() -> TiagoKinematics:
    return TiagoKinematics()


@pytest.fixture(scope="session")
def pb_robot():
    """TIAGo loaded by the simulation's own loader in a private DIRECT client."""
    from sim.robot import Tiago

    client = p.connect(p.DIRECT)
    robot = Tiago(client)
    yield robot
    p.disconnect(client)
