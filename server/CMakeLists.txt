# server/: see README.md
