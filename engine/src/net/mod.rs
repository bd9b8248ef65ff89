//! The paper's network (PSMNet-derived) through tch.

pub mod device;
