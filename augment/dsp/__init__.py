"""The DSP core: arrays in, arrays out; no file I/O (paper Sec. III-IV)."""
