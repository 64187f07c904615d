// camd's trace player for the co-simulation testbenches (tests/rtl/README.md has the trace
// format), included into a testbench module that has `mclk`, `cmd_ad`, `cmd_stb` and the tasks
// `sync` (a frame sync and its record lines) and `drain` (wait until the block has sent what
// it can; empty where nothing needs waiting for).

// Idle cycles after each bus write: the AXI-to-command-bus bridge never sends two writes
// back to back either.
localparam WRITE_GAP = 2;

// One register write on the byte-serial command bus, as x393's `cmd_deser` expects it:
// address low byte with `cmd_stb`, address high byte, data bytes D0 (least significant)..D3.
task bus_write(input [15:0] addr, input [31:0] data);
    begin
        @(posedge mclk) begin cmd_stb <= 1; cmd_ad <= addr[7:0]; end
        @(posedge mclk) begin cmd_stb <= 0; cmd_ad <= addr[15:8]; end
        @(posedge mclk) cmd_ad <= data[7:0];
        @(posedge mclk) cmd_ad <= data[15:8];
        @(posedge mclk) cmd_ad <= data[23:16];
        @(posedge mclk) cmd_ad <= data[31:24];
        @(posedge mclk) cmd_ad <= 0;
        repeat (WRITE_GAP) @(posedge mclk);
    end
endtask

integer          trace_fd, trace_got, trace_n;
reg [8*1024-1:0] trace_name;
reg  [8*256-1:0] trace_line;
reg        [7:0] trace_op;
reg       [31:0] trace_a, trace_d;

// Opens the trace named by `+trace=FILE`; ends the simulation if there is none.
task open_trace;
    begin
        if (!$value$plusargs("trace=%s", trace_name)) begin
            $display("# no +trace=FILE");
            $finish;
        end
        trace_fd = $fopen(trace_name, "r");
        if (trace_fd == 0) begin
            $display("# cannot open the trace");
            $finish;
        end
    end
endtask

// Plays the whole trace.
task play_trace;
    begin
        while (!$feof(trace_fd)) begin
            trace_line = 0;
            trace_got = $fgets(trace_line, trace_fd);
            if (trace_got > 0) begin
                trace_op = trace_line[8*trace_got-1 -: 8];
                if (trace_op == "w") begin
                    trace_n = $sscanf(trace_line, "w %h %h", trace_a, trace_d);
                    if (trace_n == 2) bus_write(trace_a[15:0], trace_d);
                    else $display("# bad write line");
                end else if (trace_op == "s") begin
                    sync;
                end else if (trace_op == "d") begin
                    drain;
                end else if (trace_op == "i") begin
                    trace_n = $sscanf(trace_line, "i %d", trace_a);
                    if (trace_n == 1) repeat (trace_a) @(posedge mclk);
                    else $display("# bad idle line");
                end
            end
        end
    end
endtask
