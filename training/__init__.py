"""Training, evaluation and the ``cascade-formation`` command line."""
