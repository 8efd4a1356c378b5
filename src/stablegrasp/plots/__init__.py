"""Pictures of the pipeline's results, one module per stage (``dataset``, ``labels``, ...)."""
