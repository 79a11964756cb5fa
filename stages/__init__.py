"""One module per stage; each declares its config, its backend registry and its Stage class."""
