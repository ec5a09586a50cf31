pub mod gat;
