float32[] values
duration[2] spans
