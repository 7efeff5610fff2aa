"""A robot as a user writes one (`env.robot._target_=helper_robots.LabRobot`), for tests.

Its "hardware" is a ManiSkill sim that the pipeline cannot see into: it is reached only through the
:class:`~sarl_torchrl.envs.robot.Robot` methods a real robot implements (no ``unwrapped`` scene, no
simulator for the prompt oracle), so a run over it exercises the path a user's robot takes.
"""

from __future__ import annotations

from sarl_torchrl.envs.robot import Robot, SimRobot

MADE: list[str] = []  # one entry per LabRobot made in this process (a run's train and eval envs share one)


class LabRobot(Robot):
    def __init__(self, hardware: str, name: str = "lab-robot", image_size: int = 256):
        self._hw = SimRobot(hardware, image_size=image_size)
        hw = self._hw
        self.name, self.instruction, self.max_episode_steps = name, hw.instruction, hw.max_episode_steps
        self.objects, self.object_names, self.stage_names = hw.objects, hw.object_names, hw.stage_names
        self.scene_camera, self.cameras = hw.scene_camera, hw.cameras
        self.action_low, self.action_high = hw.action_low, hw.action_high
        self.closed = False
        MADE.append(name)

    def reset(self, seed):
        self._hw.reset(seed)

    def proprio(self):
        return self._hw.proprio()

    def capture(self, names, depth=False):
        return self._hw.capture(names, depth)

    def calibration(self, name):
        return self._hw.calibration(name)

    def act(self, action):
        self._hw.act(action)

    def evaluate(self):
        return self._hw.evaluate()

    def close(self):
        self.closed = True
        self._hw.close()
