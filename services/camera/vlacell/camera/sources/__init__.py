"""Camera sources behind one interface (registry names: ``zenoh``, ``opencv``, ``synthetic``)."""
