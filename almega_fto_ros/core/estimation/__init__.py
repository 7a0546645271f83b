"""From states to estimates: the observers (GMO eqs. 5-6, FTO eqs. 13-25), the
compiled kernel, the state stream, collision detection and the tool wrench."""
