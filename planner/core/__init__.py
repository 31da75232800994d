"""The base layer: string enums, argument checks, the error base, the on-disk cache, the optional JIT.
"""
