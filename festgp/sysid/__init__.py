"""System identification on logged laps: data windows, fit-able parameters, rollout loss, the
gradient-descent fit and the fitted-YAML writer; the car's limits (grip, steering and drivetrain
delays) with their uncertainty (``limits``, ``actuators``, ``identification``, ``channels``)."""
