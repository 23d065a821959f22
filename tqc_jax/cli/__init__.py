"""The command lines: `tqc-train` / `scripts/train.py` and `tqc-evaluate` / `scripts/evaluate.py` (`main`), the
evaluation of exported policies (`evaluate`) and what every entry point shares (`common`: exit statuses,
one-line errors, tyro).

May import: every package below it (`analysis`, `run`, `training`, `data`, `config`, `agents`, `core`);
never the experiments.
"""
