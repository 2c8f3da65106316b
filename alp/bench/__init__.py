"""Measurement, apart from the library: throughput of the env (``env``) and of Stage 1's loop
(``pretrain``), as ``alp bench`` prints them (``alp.cli.bench`` parses the command line and
calls these functions with plain values). ``sample_factory.sh`` (package data) runs Sample
Factory 2.1.1 in a venv of its own, for ``alp bench pretrain --reference sample-factory``.
"""
