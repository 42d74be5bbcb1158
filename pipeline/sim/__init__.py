"""The simulated volunteer and rig (stage `simulate`): scene/protocol (`scene`), human motor
model (`motor`), sensors and faults (`sensors`), one trial end to end (`trial`).
See `pipeline/sim/README.md` for the models, their sources and the fault rates."""
