"""Generated C: the compiled-code cache (:mod:`.cache`) and the buffer helpers (:mod:`.cbuf`)."""

from calibopt.codegen.cache import (
    CacheEntry,
    CompiledCache,
    CompilerUnavailable,
    default_cache,
    external,
    find_compiler,
    warn_once,
)
from calibopt.codegen.cbuf import as_long_ptr, as_ptr, declare, ptr_array

__all__ = ["CacheEntry", "CompiledCache", "CompilerUnavailable", "as_long_ptr", "as_ptr", "declare",
           "default_cache", "external", "find_compiler", "ptr_array", "warn_once"]
