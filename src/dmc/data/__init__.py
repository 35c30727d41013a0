"""Datasets: the ``Transitions`` type, readers and writers, summaries and the fidelity check."""

from dmc.data.check import fidelity, one_step_errors
from dmc.data.hdf5 import read_hdf5, recover_timeouts, write_hdf5
from dmc.data.info import summarize
from dmc.data.load import check_domain, load
from dmc.data.minari_io import read_minari, write_minari
from dmc.data.npz import read_npz, write_npz
from dmc.data.transitions import DatasetError, Transitions, concatenate
from dmc.data.validate import check_for_domain, check_same_robot

__all__ = [
    "DatasetError", "Transitions", "check_domain", "check_for_domain", "check_same_robot", "concatenate",
    "fidelity", "load", "one_step_errors",
    "read_hdf5", "read_minari", "read_npz", "recover_timeouts", "summarize", "write_hdf5", "write_minari", "write_npz",
]
