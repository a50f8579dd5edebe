"""The paper's evaluation, as a library; `python -m mjx_toolgym.evaluate` is its CLI.

- `protocol`: the fixed evaluation instances, classic MuJoCo and MJX runs, per-method rows,
  baselines in blocks of alike size, sampled actions.
- `report`: the Markdown, CSV and JSON results, the Fig. 4 bar chart, sim-to-sim gaps.
- `shift`: the robustness evaluation, the same instances under fixed shifts of the physics
  (`evaluate --shift`); `shift_report`: its tables, JSON record and heat map.
"""
