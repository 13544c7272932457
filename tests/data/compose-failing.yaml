services:
  steady:
    command: ["python", "tests/support/echo_service.py", "--name", "aux"]
  broken:
    command: ["python", "-c", "import sys, time; time.sleep(2); print('broken: giving up'); sys.exit(3)"]
