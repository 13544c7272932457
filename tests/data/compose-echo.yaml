# A small stack for the launcher's tests: two echo services on the shared runtime.
services:
  router:
    image: eclipse/zenoh:1.10.2
    x-local:
      skip: true
  first:
    command: ["python", "tests/support/echo_service.py", "--name", "aux"]
    environment:
      FLIGHTSTACK_ZENOH_MODE: client
      ECHO_MARK: from-compose
    x-local:
      environment:
        FLIGHTSTACK_ZENOH_MODE: null
  second:
    command: ["python", "tests/support/echo_service.py", "--name", "sim"]
    depends_on: [first]
  optional:
    profiles: [extra]
    command: ["python", "tests/support/echo_service.py", "--name", "estimator"]
