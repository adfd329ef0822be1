# The openpi client against a real server process (tests/serve/openpi_server.py, Debian's
# python3-websockets + python3-msgpack), and with the arena: observe-only collection through it, the
# paired evaluation and shield-in-the-loop episodes on served policies.
if(TARGET failbank::openpi)
  failbank_add_test(test_serve SANITIZE_LIGHT SOURCES openpi_client.test.cpp LIBS failbank::openpi)
  if(TARGET failbank::arena)
    failbank_add_test(test_serve_arena UNITY SEPARATE SOURCES openpi_collect.test.cpp openpi_eval.test.cpp LIBS failbank::openpi failbank::arena)
  endif()
endif()
