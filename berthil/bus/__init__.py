"""The python-can edge both ends of the bus use: bus factory, filters, the cross-process bus."""
