"""Training infrastructure shared by the teacher's and the students' training runs.

A training script is a documented dataclass of arguments plus its phases written top to bottom
(``policies/training/teacher.py`` is the example); everything around the recipe lives here:

``cli.parse(Args, argv, prog="train_x.py") -> Args``
    Typed command line (typer) from a dataclass: every field is ``--field-name`` (booleans
    ``--flag/--no-flag``), its docstring is the help; ``field(metadata={"cli": False})`` keeps a field
    internal. A bad value, or one that ``Args.__post_init__`` rejects (ValueError), is one error line
    and exit status 2, before any work.

``run.RunFolder(path, command=command_line(script, argv), fingerprint={...})``
    The run folder. ``log(name) -> MetricsLog`` (``<name>.csv``); ``start(step=)`` opens TensorBoard
    (when installed; events after `step` purged) and records the command; ``minutes()`` is the
    training wall clock over all resumed segments; ``save(state, meta, files={"replay.npz": writer})``
    writes nested tensors/state_dicts/RNG states pickle-free and atomically, with companion files
    under per-save names so state and files always match; ``load() -> (state, meta) | None`` restores
    the clock and the commands, cuts every registered log back to the rows it had at the save, and
    raises a one-line ``ResumeError`` when `fingerprint` (e.g. the network config) differs from the
    folder's. ``file(name, meta)`` is the path of a companion file of the loaded save.
    Register the logs (``run.log(...)``) before ``load()`` so that they are truncated.

``metrics.MetricsLog``
    ``append(row)`` (columns grow as new keys appear; numeric values to TensorBoard), ``rows()``,
    ``truncate(n)``.

``evaluation``
    ``evaluate_cells(policy, cells, episodes=, seed=) -> row`` (fixed-seed success / collision /
    timeout / time to goal per cell and visibility, and their means ``success_visible`` ...;
    any ``Policy``); ``selection_score(row)``; ``BestOf().offer(score) -> bool`` (best-of
    selection); ``Every(minutes).due(now) / .mark(now)`` (periodic schedules, saved by the caller).

``shipping.ship(stem, tensors, run=, metadata={config, normalisation, ...}, evaluation=, selection=)``
    Weights as safetensors + JSON with the run's exact command (and every resumed segment's),
    commit, wall-clock minutes and the evaluation (``policies.checkpoint``: SHA-256 checked on load).

``worlds.WorldMix(parse_cells("circle:5:4,square:30:4"), visibility="mixed")``
    Several kinematic worlds of different crowds stepped side by side as one vector environment,
    observations padded to one ``max_humans``.

Use validation seeds (100000+) for periodic evaluation and selection, never the README's test seeds.
"""
