# The MuJoCo arena's tests need failbank::arena (libmujoco-dev).
if(TARGET failbank::arena)
  file(GLOB _env_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.test.cpp")
  failbank_add_test(test_envs UNITY SANITIZE_LIGHT SOURCES ${_env_tests} LIBS failbank::arena)
  # The slow, labelled suite: the expert on every task and level (hidden Catch2 tag [slow]).
  add_test(NAME envs.slow.expert_all_levels COMMAND test_envs "[slow]")
  set_tests_properties(envs.slow.expert_all_levels PROPERTIES LABELS slow)
endif()
