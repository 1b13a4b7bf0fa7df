"""Sessions on disk: one folder per build, its manifest, inputs, stage outputs and locks.

``store`` is the store and the session (create, open, resume, the user's choices);
``inputs`` writes a photo's working copy; ``basics`` holds the ids and errors the app and
the command line share without importing the store; ``migrate`` reads older manifests;
``retention`` prunes old sessions.
"""
