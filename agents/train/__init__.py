"""The staged training commands, their shared scaffolding and the pipeline that chains them."""
