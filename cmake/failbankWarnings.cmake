# Warnings (and optionally -Werror, sanitizers) for failbank's own targets only: never on the
# INTERFACE target, so consumers keep their own flags.
set(FAILBANK_WARNING_FLAGS -Wall -Wextra -Wpedantic -Wshadow -Wconversion)
function(failbank_target_warnings target)
  target_compile_options(${target} PRIVATE ${FAILBANK_WARNING_FLAGS})
  if(FAILBANK_WERROR)
    target_compile_options(${target} PRIVATE -Werror)
  endif()
  if(FAILBANK_SANITIZE)
    target_compile_options(${target} PRIVATE -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
    target_link_options(${target} PRIVATE -fsanitize=address,undefined)
  endif()
endfunction()
