"""Pure metrics on arrays: no simulators, networks or file I/O."""
