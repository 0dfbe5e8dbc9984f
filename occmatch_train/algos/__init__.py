"""Training loops, one module per algorithm; importing a module registers its command."""
