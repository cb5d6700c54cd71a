"""A results folder: ``folder`` writes and opens one (suite.json, one file per run, the
lock, runs.csv loaded back); ``files`` reads every file of it back and checks it;
``manifest`` says what suite.json records besides the suite and holds a resumed suite to it."""

from .folder import FolderBusy, Store, create_folder, load_store, run_name

__all__ = ["FolderBusy", "Store", "create_folder", "load_store", "run_name"]
