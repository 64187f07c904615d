// camd's testbench for Elphel's x393 command sequencer (`cmd_frame_sequencer`, port 0's block
// at word 0x780): plays a trace of CPU register writes and frame syncs on the block's
// byte-serial command bus and records what it sends to the register bus (tests/rtl/README.md
// has both formats). The command multiplexer downstream is modelled as always ready: `ackn`
// follows `valid`, so every command is taken in the cycle it is offered.
`timescale 1ns/1ps
module cmdseq_tb;
    // mclk: 200 MHz, as on the NC393 (only cycle counts matter to the block).
    reg mclk = 0;
    always #2.5 mclk = ~mclk;

    reg         mrst = 1;
    reg   [7:0] cmd_ad = 0;
    reg         cmd_stb = 0;
    reg         frame_sync = 0;
    wire  [3:0] frame_no;
    wire [13:0] waddr;
    wire        valid;
    wire [31:0] wdata;
    wire        irq_status, irq_mask;
    wire        ackn = valid;

    cmd_frame_sequencer #(
        .CMDFRAMESEQ_ADDR(14'h780),
        .CMDFRAMESEQ_MASK(14'h7e0)
    ) dut (
        .mrst(mrst),
        .mclk(mclk),
        .cmd_ad(cmd_ad),
        .cmd_stb(cmd_stb),
        .frame_sync(frame_sync),
        .frame_no(frame_no),
        .waddr(waddr),
        .valid(valid),
        .wdata(wdata),
        .ackn(ackn),
        .is(irq_status),
        .im(irq_mask)
    );

    // Frames counted from the start of the trace; a command belongs to the frame in which it
    // leaves the block.
    integer frame = 0;
    always @(posedge mclk)
        if (valid && ackn) $display("c %0d %04x %08x", frame, waddr, wdata);

    // The frame number and interrupt bits settle a few cycles after the sync.
    localparam SYNC_SETTLE = 8;
    // A drain gives up after this many cycles (a full page takes about 4 cycles a command).
    localparam DRAIN_LIMIT = 1000;

    // Waits until the block has sent all it can: its reader is on the current page with
    // nothing left there (or it is stopped), and no command is on its way out. camd's
    // simulator has no time within a frame: a command it sends "at once" must have left the
    // RTL before the trace's next control word or frame sync. The block's internal signals
    // are read through hierarchical names; they are not changed.
    task drain;
        integer cycles;
        begin
            // A write just made reaches the page pointers a few cycles after the bus.
            repeat (8) @(posedge mclk);
            cycles = 0;
            while (cycles < DRAIN_LIMIT
                   && !((!dut.seq_enrun
                         || (dut.page_r == dut.wpage_asap && !dut.commands_pending))
                        && !valid && dut.read_busy == 0 && dut.page_r_inc == 0
                        && dut.wpage_inc == 0 && !dut.next_frame_rq)) begin
                @(posedge mclk);
                cycles = cycles + 1;
            end
            repeat (2) @(posedge mclk);
        end
    endtask

    task sync;
        begin
            drain;
            @(posedge mclk) begin frame_sync <= 1; frame <= frame + 1; end
            @(posedge mclk) frame_sync <= 0;
            repeat (SYNC_SETTLE) @(posedge mclk);
            $display("n %0d %x", frame, frame_no);
            $display("q %0d %0d %0d", frame, irq_status, irq_mask);
            drain;
        end
    endtask

    `include "trace_player.vh"

    initial begin
        open_trace;
        // Power-on: the block resets itself (por) and clears its 16 pages.
        repeat (4) @(posedge mclk);
        mrst <= 0;
        repeat (64) @(posedge mclk);
        $display("n %0d %x", frame, frame_no);
        play_trace;
        repeat (16) @(posedge mclk);
        $display("end");
        $finish;
    end
endmodule
