"""The fault suite of issue 9: the real installed processes, faults injected from outside."""
