"""Operator-side tools: the ``sandbot`` CLI, the CAN client and the plant."""
