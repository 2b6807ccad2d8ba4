"""Sub-commands of the hcbf command line, one module each."""
