"""The wizard's step pages (run by st.navigation from app/main.py; a package so that `pip install .` ships them)."""
