# The launcher's shutdown rules: an observer starts first and stops last; a service that does
# not exit 0 on SIGTERM makes the whole run fail.
services:
  worker:
    command: ["python", "tests/support/echo_service.py", "--name", "sim"]
  watcher:
    command: ["python", "tests/support/echo_service.py", "--name", "aux"]
    x-local:
      observer: true
  sloppy:
    profiles: [sloppy]
    command: ["python", "-c", "import signal, sys, time; signal.signal(signal.SIGTERM, lambda *a: sys.exit(4)); print('sloppy', 'ready', flush=True); time.sleep(60)"]
