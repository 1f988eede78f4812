"""The NXTway-GS robot: parameters, linear and nonlinear models, actuators, sensors, gain design."""
