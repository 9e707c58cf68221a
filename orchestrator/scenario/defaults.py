"""Every key a scenario may set, with its default and its meaning.

This table is the single documented list of scenario keys: the loader checks
types against these defaults, so it is also the schema. `--set KEY=VALUE`
accepts any key listed here.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[2]
SCENARIO_DIR = REPO_ROOT / "scenarios"

DEFAULTS: dict[str, Any] = {
    "name": "unnamed",  # run name, used in the run id
    "description": "",
    "simulation": {
        "step": 0.001,  # control period h [s]; FMUs step by it, controllers hold u over it
        "duration": 20.0,  # [s], a whole number of periods
        "seed": 1,  # NN input layers and link models derive their seeds from it
        "on_agent_loss": "abort",  # "abort" | "hold" | "zero"
        "step_deadline": 5.0,  # [s] wall time a lockstep step may wait for a message
        # [s] how long the orchestrator waits before step 0 for every participant's token and
        # hello (a participant started by hand or --external: docs/WIRE.md)
        "join_timeout": 60.0,
        # [s] the summary's sync metrics are over the last this many seconds of a run; a run
        # no longer than this is reported whole, as a transient, never as a steady state
        "metrics_window": 5.0,
        # [Hz of simulated time] how often the trace's 3D scene (viz/scene, viz/tf) is drawn;
        # derived from the recorded messages, nothing more on the bus. 0: no scene
        "viewer_rate": 50.0,
        # [rad] the run has diverged (its own outcome and exit code, docs/FAILURES.md,
        # "Diverged") at the first step where a follower's |q_i - q_0| is beyond this, or a value
        # is not finite. 100 rad is ~280x the largest disagreement the network study measured
        # (0.36 rad at 50 steps of delay) and ~300 decades short of where doubles end
        "divergence_bound": 100.0,
        # [rad/s] the same for |qd_i - qd_0|: ~600x the largest measured (17 rad/s, the
        # initial transient of default at 50 steps of delay)
        "divergence_velocity_bound": 1e4,
        # before a run: the spectral radius of the sampled closed loop at h, linearised at the
        # initial state (docs/PROTOCOL.md §7). "refuse": an unstable loop is one line and exit
        # 2, naming the largest stable c; "warn": that line on stderr, then run; "off": no check
        "sampling_check": "refuse",
    },
    "graph": {
        "followers": 5,  # N, numbered 1..N; the leader is 0
        "edges": [[1, 2], [2, 3], [3, 4], [4, 5], [5, 1], [3, 1], [4, 2]],  # [j, i]: i receives from j
        "weights": 1.0,  # a_ij: one number for all edges or one per edge
        "pinned": {"3": 1.0},  # follower -> pinning gain b_i
    },
    "control": {
        "c": 100.0,  # coupling gain of (28)
        "lambda": 10.0,  # λ of (14)
        "kappa": 0.001,  # κ of (30)
        "adaptation_gain": 5000.0,  # Π_i, F_i = Π_i I, of (30)
        "neurons": 10,  # η_i, log-sigmoid units
        "slope": 1.0,  # k of 1/(1+e^{-k s})
        "input_scale": 1.0,  # input weights and biases ~ U(-s, s), seeded
        # "scenario", "theorem" (λ, c from (31)-(32)), or "sampled": λ, c and Π chosen for h with
        # a gain margin of 2 (docs/PROTOCOL.md §7, (S7)); the file's λ and Π are upper bounds
        "gains": "scenario",
        # p_i of (30): "corrected" (docs/PROTOCOL.md §1), "chapter", or "local" (p_i = 1)
        "lyapunov_weights": "corrected",
        # the follower's control law (docs/PROTOCOL.md §C1): "das-lewis" (Theorem 1), a built-in
        # name, or "package.module:Class" importable from the scenario file's folder or the
        # environment
        "protocol": "das-lewis",
        "options": {},  # a user's controller's own settings, as it wants them (free table)
        # das-lewis-age: (30) adapts only while every value used is at most this many steps old
        "adapt_max_age": 2,
        # ren-beard: u_i = k (e_i¹ + γ e_i²); k [N m/rad] and γ [s] (k = c λ, γ = 1/λ of the defaults)
        "consensus_gain": 1000.0,
        "consensus_gamma": 0.1,
        # fmu: the controller FMU (co-simulation), its path relative to the scenario file's folder;
        # map: role -> FMU variable, inputs e1, e2 (required), position, velocity, output torque
        "fmu": {
            "path": "",
            "map": {"e1": "e1", "e2": "e2", "position": "q", "velocity": "qd", "torque": "u"},
            "parameters": {},  # name -> value of the FMU's real parameters
        },
    },
    "leader": {
        "signal": "sine",  # "sine" | "step" | "square" | "sines"
        "beta": 1.0,  # [rad/s] sine: ρ = amplitude sin βt
        "amplitude": 1.0,  # [rad] sine, step, square
        "step_time": 1.0,  # [s] step
        "period": 4.0,  # [s] square
        "sharpness": 5.0,  # square: tanh steepness
        "amplitudes": [0.6, 0.3],  # [rad] sines
        "frequencies": [1.0, 2.7],  # [rad/s] sines
        "phases": [0.0, 0.5],  # [rad] sines
        "m0": 1.0,  # (64)
        "d0": 0.5,
        "k0": 1.0,
        "K1": 100.0,  # (65)
        "K2": 20.0,
    },
    "plants": {
        "default": {
            # absolute, or relative: to the scenario file's folder when a file writes it, to the
            # current directory when --set gives it, and (this default only) to the repository root
            "fmu": "build/fmus/fmi2/Pendulum.fmu",
            # true: this plant is served over the bus by a device (`cosim device --plant N`, or a
            # real arm's driver: docs/WIRE.md §8) instead of being stepped in the orchestrator;
            # the device steps this fmu (or the arm) by its own clock
            "device": False,
            # [s] wall time from the torque of a step to the device's state: a state later than
            # this is a missed deadline, recorded and counted (the run goes on; none at all within
            # simulation.step_deadline ends it). 0: the control period, simulation.step
            "device_deadline": 0.0,
            # role -> variable, or { name = "phi", scale = 0.0174533, offset = 0.0 } when the FMU
            # is not in SI: SI = scale * value + offset (the inverse for the torque it is given)
            "map": {"torque": "u", "position": "q", "velocity": "qd", "truth": "f"},
            "parameters": {},  # name -> value of the FMU variable's own type and shape
            # an SSV file of parameter values (SSP), below `parameters`: "" for none
            "parameter_set": "",
            # an SSP system's (.ssp / .ssd) master: "gauss-seidel" steps each component with
            # its sources' outputs of this step, "jacobi" with those of the last (libcosim's)
            "algorithm": "gauss-seidel",
            "structural_parameters": {},  # FMI 3.0, set in configuration mode
            # how a model-exchange-only FMU is integrated over each control period (a
            # co-simulation FMU integrates itself and ignores this)
            "solver": {
                "method": "cvode",  # "cvode" (fmpy's CVode, BDF) | "euler" (fixed-step, fmpy's)
                "relative_tolerance": 1e-8,  # cvode; absolute = relative * each state's nominal
                "max_step": 0.0,  # [s] largest internal step; 0: cvode chooses, euler takes h/10
            },
        }
    },
    "links": {
        "default": {
            "model": "bernoulli",  # "bernoulli" | "gilbert_elliott"
            "p": 0.0,
            "p_good_bad": 0.0,
            "p_bad_good": 1.0,
            "loss_good": 0.0,
            "loss_bad": 1.0,
            "delay": 0,  # [steps]
            "jitter": 0,  # [steps], uniform extra delay 0..jitter
        }
    },
}

PLANT_KEYS = DEFAULTS["plants"]["default"]
LINK_KEYS = DEFAULTS["links"]["default"]
FREE_TABLES = {"pinned", "map", "parameters", "structural_parameters", "options"}  # keys chosen by the user
CHOICES = {
    "simulation.on_agent_loss": ("abort", "hold", "zero"),
    "simulation.sampling_check": ("refuse", "warn", "off"),
    "control.gains": ("scenario", "theorem", "sampled"),
    "control.lyapunov_weights": ("corrected", "chapter", "local"),
    "leader.signal": ("sine", "step", "square", "sines"),
    "links.model": ("bernoulli", "gilbert_elliott"),
    "plants.algorithm": ("gauss-seidel", "jacobi"),
}

REPLACED_WHOLE = {"pinned", "map"}  # tables a scenario states in full, not key by key


def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` laid over ``base`` key by key (tables in REPLACED_WHOLE replaced whole)."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict) and key not in REPLACED_WHOLE:
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out
