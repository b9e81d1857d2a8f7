# proto/: see README.md
