"""``alp reproduce``: the paper's tables as one graph of cached runs, and a report beside the paper.

tables.py   what each table compares (declarative: methods, representations, rows)
graph.py    tables -> nodes (eval sets, pretraining, policy maps, fine-tunes, evaluations) with cache keys
node.py     runs one node in its own process (``python -m alp.reproduce.node``), resumable
launch.py   runs a graph: local processes (concurrent.futures), or Ray tasks
report.py   report.md / report.html from the small results under docs/results-SCALE/
(the CLI, ``alp reproduce``, is alp/cli/reproduce.py)
"""
