"""Teaching by a person: the session, its pacing, snapshots, controls and the window.

Nothing is imported here: the modules need pygame (``pip install -e ".[teach]"``).
"""
