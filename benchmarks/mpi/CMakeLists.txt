# mpi_scaling: the MPI runner's throughput and per-cell overhead (run.sh drives it under mpirun).
if(TARGET failbank::mpi AND TARGET failbank::arena)
  add_executable(mpi_scaling mpi_scaling.cpp)
  target_link_libraries(mpi_scaling PRIVATE failbank::mpi failbank::arena)
  failbank_own_target(mpi_scaling program)  # not Google Benchmark: mpirun drives it (run.sh)
  failbank_target_warnings(mpi_scaling)
endif()
