"""The fleet launcher's parts: the declarative fleet file, process supervision and status."""
