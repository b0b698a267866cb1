"""A lab's own package, installed beside hil (here: found on sys.path with its dist-info), that
adds a device scheme, a study and a pose-source kind without any edit to hil."""
