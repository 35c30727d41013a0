"""Tasks, profiles, algorithms, the staged and cached pipeline."""

from dmc.experiments.algos import ALGOS, Algo, get_algo
from dmc.experiments.pipeline import run, run_seeds
from dmc.experiments.profiles import PROFILES, RunProfile, get_run_profile
from dmc.experiments.tasks import Task, paper_tasks, parse_task

__all__ = ["ALGOS", "PROFILES", "Algo", "RunProfile", "Task", "get_algo", "get_run_profile", "paper_tasks",
           "parse_task", "run", "run_seeds"]
