//! Shared helpers of the integration tests.
#![allow(dead_code)]

pub mod app;
pub mod browser;
pub mod child;
pub mod openai_server;
pub mod postgres;
pub mod serve_process;
