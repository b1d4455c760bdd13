"""Table I of the paper, the comparative study: every trajectory model on the same data and
budget (``cict experiment table1``; runner: :mod:`experiments.comparative`).

    cict experiment table1 --budget quick --out runs/table1 [--dataset NAME/CONFIG]
        [--models CI+CT,CI+Poly,...] [--seeds N]

Rows (the switches of ``cict train-trajectory --set``; the defaults are CI+CT):

* CI+CT (ours): potential maps, CNN + GRU, the neural trajectory.
* CI+Poly: the same encoder, a degree-5 polynomial per axis (analytic derivatives).
* CI+DT / CI+DT+RNN: a discrete trajectory (30 positions and velocities) from the K maps
  stacked along channels into one CNN / through the CNN + GRU.
* NI+DT / NI+DT+RNN: no intention, the K raw camera frames instead of the maps.
* DI+DT / DI+CT: discrete intention, the camera frames and one output branch per route
  command (conditional imitation learning).
* VTGNet (Cai et al. 2020, VTGNet-style): the camera frames and the ego's motion at each past
  frame (positions in the ego frame of t0, speed, yaw rate: the dataset's ``motion_history``)
  through the CNN and an LSTM, one discrete-trajectory branch per route command. Differences
  from the publication: README, "Reproducing the paper".
* CI+DWA: the dynamic window approach on the potential map of t0 (no learning).
* constant velocity, constant acceleration, CTRV, CTRA: kinematic extrapolations of the state at
  t0.

On a dataset without camera frames or route commands (kitti_odometry) the NI, DI and VTGNet
rows are left out and the table says so; so is VTGNet on a build without ``motion_history``
(synthetic_driving before version 1.1.0: the reason says to rebuild).
"""

from __future__ import annotations

MODELS = {
    "CI+CT": {},
    "CI+Poly": {"model.head": "polynomial"},
    "CI+DT": {"model.head": "discrete", "model.encoder": "stacked"},
    "CI+DT+RNN": {"model.head": "discrete"},
    "NI+DT": {"model.inputs": "camera", "model.head": "discrete", "model.encoder": "stacked"},
    "NI+DT+RNN": {"model.inputs": "camera", "model.head": "discrete"},
    "DI+DT": {"model.inputs": "camera", "model.branches": "command", "model.head": "discrete"},
    "DI+CT": {"model.inputs": "camera", "model.branches": "command"},
    "VTGNet": {"model.inputs": "camera", "model.motion_input": "history",
               "model.encoder": "lstm", "model.branches": "command", "model.head": "discrete"},
}
