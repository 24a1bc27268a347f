"""The engine side: the engine and sensor models, faults, scenarios, the simulated ECU and its emulator,
and labelled windows for training."""
