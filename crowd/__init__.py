"""The application layer: shots, outputs and the ``crowd`` command line.

Today it runs the built-in demo shot (``crowd demo``); scene files, cycle libraries, the rigid layer and
caches come with the crowd-shot issues.
"""
