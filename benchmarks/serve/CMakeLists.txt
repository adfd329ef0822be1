# Round-trip overhead of one openpi inference on localhost (C++ OpenpiClient); run_roundtrip.py
# runs it side by side with openpi's Python client protocol on the same server.
if(TARGET failbank::openpi)
  find_package(CLI11 CONFIG REQUIRED)
  failbank_add_benchmark(bench_openpi_roundtrip SOURCES openpi_roundtrip.cpp LIBS failbank::openpi CLI11::CLI11)
endif()
