fn main() {
    std::process::exit(dataflow::cli::main());
}
