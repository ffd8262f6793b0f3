"""SC-Depth v1 trainer with AugUndo, the synthetic driving world, metrics and evaluation.

Command line: ``python -m integrations.sc_depth {synth,train,eval} ...``.
"""
