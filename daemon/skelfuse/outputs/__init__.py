"""Where the results leave: the PLC safety telegram (pure codec and checker) and the serial
line that carries it."""
