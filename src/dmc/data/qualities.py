"""The dataset qualities of D4RL and their short forms in task names (``hopper-gravity-m-me``): the
one table that dataset making, task names and the published target files all read."""

QUALITIES = {"r": "random", "m": "medium", "mr": "medium-replay", "me": "medium-expert", "e": "expert"}
SHORT_OF = {v: k for k, v in QUALITIES.items()}
TARGET_SHORT = ("m", "me", "e")  # the qualities of the published ODRL/OTDF target files
SOURCE_SHORT = ("m", "mr", "me")  # the paper's source qualities
