"""Policy runners behind one interface (registry names: ``lerobot``, ``scripted``, ``random``)."""
