"""The ``sandbot`` command line."""
