//! WEAVER trainable-parameter layout (EMA order, reference section 10.4).
