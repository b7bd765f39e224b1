"""Guidance, navigation and control: the altitude (chapter 3) and planar (chapter 4) controllers, the
flight controller of 5.5, the estimator, the mocap gate, the differentiators, the mission sequencer,
the failsafe, the gain synthesis (3.4) and the stages the controller nodes run. On the base and the models."""
