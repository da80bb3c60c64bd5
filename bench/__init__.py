"""tilecast's benchmark (`tilecast bench`): the paper's protocol and tables, kept apart from the
tests (testpaths = ["tests"]) but installed with the package as tilecast.bench."""
