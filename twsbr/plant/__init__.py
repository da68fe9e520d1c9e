"""The one robot model: parameters, equations of motion, sensors, actuator,
linearization and the batch closed-loop simulator.

Simulation, identification and tuning all use this package, so a change to
the physics is made once, here.
"""

from twsbr.plant.actuator import PWM_MAX, effective_pwm, motor_torque, quantize_pwm
from twsbr.plant.control import Controller, ControllerBank, Measurements
from twsbr.plant.dynamics import accelerations, mechanical_energy, state_derivative
from twsbr.plant.linear import STATE_NAMES, LinearModel, c2d_zoh, linearize
from twsbr.plant.params import PARAM_UNITS, RobotParams, load_robot, save_robot
from twsbr.plant.result import SimResult
from twsbr.plant.scenario import Scenario
from twsbr.plant.sensors import ComplementaryFilter, SensorConfig
from twsbr.plant.simulate import FALL_ANGLE, Simulator, simulate

__all__ = [
    "FALL_ANGLE",
    "PWM_MAX",
    "PARAM_UNITS",
    "STATE_NAMES",
    "ComplementaryFilter",
    "Controller",
    "ControllerBank",
    "LinearModel",
    "Measurements",
    "RobotParams",
    "Scenario",
    "SensorConfig",
    "SimResult",
    "Simulator",
    "accelerations",
    "c2d_zoh",
    "effective_pwm",
    "linearize",
    "load_robot",
    "mechanical_energy",
    "motor_torque",
    "quantize_pwm",
    "save_robot",
    "simulate",
    "state_derivative",
]
