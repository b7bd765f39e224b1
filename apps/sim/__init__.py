"""The simulator's parts; its process and loop are apps/plant_sim.py. vehicle: each simulated blimp
(plant, mocap, the board behind the emulated XBees, injected faults); simulator: the step in three
parts and the run's files; natnet_server: the emulated Motive; board_emulator: the emulated XBee and
board on a pseudo-terminal."""
