//! Shared helpers of the integration tests.
#![allow(dead_code)]

pub mod app;
pub mod openai_server;
