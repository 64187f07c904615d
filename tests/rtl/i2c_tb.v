// camd's testbench for Elphel's x393 I²C sequencer (`sensor_i2c`, port 0's block: control at
// word 0x402, absolute pages 0x410..0x41f, relative pages 0x420..0x42f, the module's default
// parameters, which are x393_parameters.vh's SENSOR_GROUP_ADDR 0x400 + SENSI2C_*_RADDR).
//
// It plays a trace (tests/rtl/README.md: `w AAAA DDDDDDDD`, `s`, `i N`) on the block's
// byte-serial command bus and records, on standard output:
//
//   n F H          after each frame sync (and once after power-up): the block's own 4-bit frame
//                  number, read through the hierarchical reference `dut.frame_num` (the wire the
//                  block puts into its status word as `frame_num[3:0]`; see "status" below)
//   x F T B0 B1 .. one I²C transaction, printed at its STOP: F = frame count (number of `s`
//                  lines played before the STOP), T = mclk cycles from START to STOP (decimal),
//                  B0 = the address byte (8-bit, R/W in bit 0), then every further byte, all in
//                  hex. A byte that was not acknowledged carries the suffix `n`; a repeated
//                  START appears as the token `r` before the address byte that follows it.
//   end            the trace ended
//   # ...          diagnostics; with `+timing`, after each `x` line:
//                  `# t start=C scl_period=P gap_after_stop=G` (mclk cycles: START, between
//                  the first two SCL rises, from the previous STOP to this START), and
//                  `# sync F cycle=C` at each frame sync (C: the cycle frame_sync is high)
//
// What the testbench models around the block, and why:
//
// - mclk: 200 MHz (x393.v: "mclk ... (currently 200MHz)"). The block counts mclk cycles only;
//   the period matters for converting T to time.
// - FPGA configuration: every flip-flop of a Xilinx FPGA starts at 0 (GSR) and block RAMs
//   start zeroed. Icarus starts regs at X, and many of the block's regs have no reset
//   (req_clr, wpage0_inc, wpage0, the write-pointer RAM, ...): the frame number would read x
//   until the first bus writes flush it, and words never written (which the block does send
//   in some overrun cases) would read X instead of 0. So at time 0 the testbench loads 0 into
//   the block's regs and memories through hierarchical references (`init_fpga`), unless
//   `+noinit` is given.
// - mrst: high for the first cycles, as the global reset after configuration.
// - frame_num_seq: in x393.v it is the command sequencer's `frame_no` of the same port, which
//   sees the same frame sync (`sof_out_mclk`). cmd_frame_sequencer changes it at the third
//   clock edge, counting the edge that samples frame_sync as the first (frame_sync ->
//   next_frame_rq -> wpage_inc[0] -> wpage_asap). The testbench models that counter: it starts
//   at `+frame0=H` (default 0) and changes at edge `+fnlat=N` after each sync (default 3,
//   1..8). Any N >= 2 looks the same to the block (it samples frame_num_seq at the second
//   edge); N = 1 (a counter that changes with the sync) makes the block run one frame ahead.
// - eof_mclk: low, unless `+eof_after=N` (N > 0) is given: then it pulses N mclk cycles after
//   each frame sync (end of the frame that sync started; only the EOF mode, control bits [9:8]
//   = 3, uses it).
// - status: the block's status packets are acknowledged like the status router would (one
//   `status_start` cycle per request) and decoded; each prints `# status F WWWWWWWW frame=H`,
//   WWWWWWWW being the 32-bit word as the CPU reads it (x393_sensor.py: frame_num in [15:12],
//   busy [10], seq [31:26]). The block only sends status after its status control word is
//   written (word 0x403, mode in [7:6]), so the `n` lines do not depend on it.
// - I²C bus: SCL and SDA are open-drain lines with pull-ups. sensor_i2c_io.v drives each pad
//   with `T = !xx_en`, so the block drives a line with xx_out while xx_en = 1 and releases it
//   while xx_en = 0 (SCL is driven push-pull while the sequencer runs). A line is the wired-AND
//   of what the master drives (released = 1) and of the slave's pull-down.
// - I²C slave: acknowledges every byte it receives, whatever the address. For reads (R/W = 1)
//   it sends the bytes of a small 16-bit register file (big-endian, address set by the first
//   byte of a preceding write, auto-incrementing), so read table entries can be exercised too.
//   No clock stretching.
`timescale 1ns/1ps
module i2c_tb;
    reg mclk = 0;
    always #2.5 mclk = ~mclk;

    reg         mrst = 1;
    reg   [7:0] cmd_ad = 0;
    reg         cmd_stb = 0;
    reg         frame_sync = 0;
    reg         eof_mclk = 0;
    reg   [3:0] frame_num_seq = 0;
    wire  [7:0] status_ad;
    wire        status_rq;
    reg         status_start = 0;
    wire        scl_out, sda_out, scl_en, sda_en;

    // The bus lines (1 = released / pulled up).
    reg         slave_sda_low = 0;
    wire        scl_line = scl_en ? scl_out : 1'b1;
    wire        sda_line = (sda_en ? sda_out : 1'b1) & !slave_sda_low;

    sensor_i2c dut (
        .mrst(mrst),
        .mclk(mclk),
        .cmd_ad(cmd_ad),
        .cmd_stb(cmd_stb),
        .status_ad(status_ad),
        .status_rq(status_rq),
        .status_start(status_start),
        .frame_sync(frame_sync),
        .frame_num_seq(frame_num_seq),
        .eof_mclk(eof_mclk),
        .sda_in(sda_line),
        .scl_in(scl_line),
        .scl_out(scl_out),
        .sda_out(sda_out),
        .scl_en(scl_en),
        .sda_en(sda_en)
    );

    integer cycle = 0;     // mclk cycles since time 0
    integer frame = 0;     // frame syncs played so far
    always @(posedge mclk) cycle <= cycle + 1;

    // ------------------------------------------------------------------ options
    integer fnlat = 3;     // edge (the frame_sync sample = 1) at which frame_num_seq changes
    integer eof_after = 0; // 0: eof_mclk stays low
    reg [3:0] frame0 = 0;
    reg     timing = 0;    // +timing: extra `#` lines with cycle counts

    // ------------------------------------------------------------------ FPGA power-up state
    integer k;
    task init_fpga;
        begin
            // sensor_i2c
            dut.di_r = 0; dut.wpage0 = 0; dut.wpage_prev = 0; dut.page_r = 0;
            dut.wpage_wr = 0; dut.wpage_wr_only = 0; dut.wpage0_inc = 0;
            dut.reset_cmd = 0; dut.run_cmd = 0; dut.twe = 0; dut.active_cmd = 0;
            dut.active_sda = 0; dut.early_release_0 = 0; dut.reset_on = 0; dut.i2c_enrun = 0;
            dut.we_fifo_wp = 0; dut.req_clr = 0;
            for (k = 0; k < 16; k = k + 1) dut.fifo_wr_pointers_ram[k] = 0;
            dut.fifo_wr_pointers_outw_r = 0; dut.fifo_wr_pointers_outr_r = 0;
            dut.i2c_cmd_wa = 0; dut.i2c_cmd_we = 0; dut.page_r_inc = 0; dut.rpointer = 0;
            dut.i2c_start = 0; dut.i2c_run_d = 0; dut.i2c_fifo_rd = 0; dut.i2c_fifo_cntrl = 0;
            dut.busy = 0; dut.busy_cntr = 0; dut.wen_r = 0; dut.wen_fifo = 0;
            dut.scl_en_soft = 0; dut.scl_soft = 0; dut.sda_en_soft = 0; dut.sda_soft = 0;
            dut.use_eof = 0; dut.sync_to_seq = 0; dut.sync_to_eof = 0;
            dut.last_wp = 0; dut.last_wp_d = 0; dut.was_asap = 0; dut.last_wpage = 0;
            dut.fifo_fill = 0; dut.wr_full_r = 0;
            // sensor_i2c_prot
            dut.sensor_i2c_prot_i.twa = 0; dut.sensor_i2c_prot_i.reg_ah = 0;
            dut.sensor_i2c_prot_i.slave_a_rah = 0; dut.sensor_i2c_prot_i.num_bytes_send = 0;
            dut.sensor_i2c_prot_i.i2c_dly = 0; dut.sensor_i2c_prot_i.bytes_left_send = 0;
            dut.sensor_i2c_prot_i.run_reg_wr = 0; dut.sensor_i2c_prot_i.run_extra_wr = 0;
            dut.sensor_i2c_prot_i.run_reg_rd = 0; dut.sensor_i2c_prot_i.run_extra_wr_d = 0;
            dut.sensor_i2c_prot_i.run_any_d = 0; dut.sensor_i2c_prot_i.pre_cmd = 0;
            dut.sensor_i2c_prot_i.first_mem_re = 0; dut.sensor_i2c_prot_i.mem_re = 0;
            dut.sensor_i2c_prot_i.mem_valid = 0; dut.sensor_i2c_prot_i.table_re = 0;
            dut.sensor_i2c_prot_i.snd_start = 0; dut.sensor_i2c_prot_i.snd_stop = 0;
            dut.sensor_i2c_prot_i.snd9 = 0; dut.sensor_i2c_prot_i.send_seq_data = 0;
            dut.sensor_i2c_prot_i.send_rd_sa = 0; dut.sensor_i2c_prot_i.send_sa_rah = 0;
            dut.sensor_i2c_prot_i.send_rd = 0; dut.sensor_i2c_prot_i.rd_sa = 0;
            dut.sensor_i2c_prot_i.sr_in = 0; dut.sensor_i2c_prot_i.next_cmd = 0;
            dut.sensor_i2c_prot_i.next_cmd_d = 0; dut.sensor_i2c_prot_i.next_byte_wr = 0;
            dut.sensor_i2c_prot_i.read_address_bytes = 0;
            dut.sensor_i2c_prot_i.read_data_bytes = 0;
            dut.sensor_i2c_prot_i.initial_address = 0; dut.sensor_i2c_prot_i.rnw = 0;
            dut.sensor_i2c_prot_i.i2c_run = 0; dut.sensor_i2c_prot_i.i2c_busy = 0;
            dut.sensor_i2c_prot_i.seq_mem_ra = 0;
            // sensor_i2c_scl_sda
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.is_open_r = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.sr = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.dly_cntr = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.busy_r = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.pre_dly_over = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.dly_over = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.seq_start_restart = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.seq_stop = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.seq_bit = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.bits_left = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.done_r = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.sda_r = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.first_cyc = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.active_sda_r = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.active_sda_was_0 = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.early_release_r = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.rcv_r = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.dout = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.dout_stb = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.scl = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.sda = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.sda_en = 0;
            dut.sensor_i2c_prot_i.sensor_i2c_scl_sda_i.bus_busy = 0;
            // read-data FIFO (fifo_same_clock): its data registers have no reset
            dut.fifo_same_clock_i2c_rdata_i.inreg = 0;
            dut.fifo_same_clock_i2c_rdata_i.outreg = 0;
            dut.fifo_same_clock_i2c_rdata_i.half_full = 0;
            for (k = 0; k < 16; k = k + 1) dut.fifo_same_clock_i2c_rdata_i.ram[k] = 0;
            // block RAMs (camd's models in tests/rtl): zeroed as after configuration
            for (k = 0; k < 32768; k = k + 1) dut.i_fifo.ram.bits[k] = 0;
            for (k = 0; k < 16384; k = k + 1) dut.sensor_i2c_prot_i.ram18_var_w_var_r_i.ram.bits[k] = 0;
        end
    endtask

    // ------------------------------------------------------------------ frame counter / EOF
    // frame_num_seq: the command sequencer's frame number; it changes at clock edge `fnlat`,
    // counting the edge that samples frame_sync as edge 1.
    reg [7:0] fs_pipe = 0;
    always @(posedge mclk) begin
        fs_pipe <= {fs_pipe[6:0], frame_sync};
        if (frame_sync && timing) $display("# sync %0d cycle=%0d", frame, cycle);
        if (fnlat >= 2 && fs_pipe[fnlat - 2]) frame_num_seq <= frame_num_seq + 1;
        else if (fnlat == 1 && frame_sync) frame_num_seq <= frame_num_seq + 1;
    end

    integer eof_cnt = 0;
    always @(posedge mclk) begin
        eof_mclk <= 0;
        if (frame_sync && eof_after > 0) eof_cnt <= eof_after;
        else if (eof_cnt > 0) begin
            eof_cnt <= eof_cnt - 1;
            if (eof_cnt == 1) eof_mclk <= 1;
        end
    end

    // ------------------------------------------------------------------ status packets
    integer     st_phase = 0;
    reg   [7:0] st_b0, st_b1, st_b2;
    reg  [31:0] st_word;
    always @(posedge mclk) begin
        if (st_phase > 0) begin
            case (st_phase)
                1: st_b0 <= status_ad;
                2: st_b1 <= status_ad;
                3: st_b2 <= status_ad;
                4: begin
                    // readback word: {seq, sda, scl} in [31:24], payload bits 25..2 in [23:0]
                    st_word = {st_b0, status_ad, st_b2, st_b1};
                    $display("# status %0d %08x frame=%x", frame, st_word, st_word[15:12]);
                end
            endcase
            st_phase <= (st_phase == 4) ? 0 : st_phase + 1;
        end else if (status_start) begin
            status_start <= 0;
            st_phase <= 1;
        end else if (status_rq) begin
            status_start <= 1;
        end
    end

    // ------------------------------------------------------------------ I²C slave
    reg         scl_q = 1, sda_q = 1;   // line levels one mclk earlier
    reg         in_tx = 0;              // between START and STOP
    reg   [3:0] bitcnt = 0;             // SCL rising edges in the current byte (0..8)
    reg   [7:0] shreg = 0;
    reg         first_byte = 0;         // the next byte is an address byte
    reg         reading = 0;            // addressed with R/W = 1: the slave sends
    reg   [7:0] tx_byte = 0;
    reg         tx_lo = 0;              // sending the low byte of a register
    reg         wr_have_ptr = 0, wr_lo = 0;
    reg   [7:0] reg_ptr = 0;
    reg   [7:0] wr_hi = 0;
    reg  [15:0] regfile [0:255];
    integer     t_start = 0;
    integer     nbytes = 0;
    reg   [7:0] rec_byte [0:63];
    reg   [1:0] rec_flag [0:63];        // [0] not acknowledged, [1] after a repeated START
    reg         pending_sr = 0;
    integer     contention = 0;
    integer     rise1 = -1, rise2 = -1; // first two SCL rises of a transaction (for +timing)
    integer     last_stop = -1;
    reg         last_nack = 0;          // the last recorded byte was not acknowledged
    integer     j;

    initial for (j = 0; j < 256; j = j + 1) regfile[j] = {j[7:0], ~j[7:0]};

    task record_byte(input [7:0] b, input nack);
        begin
            if (nbytes < 64) begin
                rec_byte[nbytes] = b;
                rec_flag[nbytes] = {pending_sr, nack};
                nbytes = nbytes + 1;
            end else if (nbytes == 64) begin
                $display("# more than 64 bytes in one transaction");
                nbytes = nbytes + 1;
            end
            pending_sr = 0;
            last_nack = nack;
        end
    endtask

    task print_transaction;
        begin
            $write("x %0d %0d", frame, cycle - t_start);
            for (j = 0; j < nbytes && j < 64; j = j + 1) begin
                if (rec_flag[j][1]) $write(" r");
                $write(" %02x", rec_byte[j]);
                if (rec_flag[j][0]) $write("n");
            end
            $display("");
            if (timing)
                $display("# t start=%0d scl_period=%0d gap_after_stop=%0d", t_start,
                         rise2 - rise1, (last_stop < 0) ? -1 : t_start - last_stop);
        end
    endtask

    // the next byte the slave sends in a read
    task load_tx;
        begin
            tx_byte = tx_lo ? regfile[reg_ptr][7:0] : regfile[reg_ptr][15:8];
            if (tx_lo) reg_ptr = reg_ptr + 1;
            tx_lo = !tx_lo;
        end
    endtask

    always @(posedge mclk) begin
        scl_q <= scl_line;
        sda_q <= sda_line;
        if (sda_en && sda_out && slave_sda_low) contention = contention + 1;
        if (scl_q && scl_line && sda_q && !sda_line) begin
            // START (or repeated START): SDA falls while SCL is high
            if (in_tx) begin
                pending_sr = 1;
                // (the SCL rise of the repeated START itself counts as one clock)
                if (bitcnt > 1) $display("# repeated START inside a byte");
            end else begin
                nbytes = 0;
                t_start = cycle;
                pending_sr = 0;
                rise1 = -1;
                rise2 = -1;
            end
            in_tx <= 1;
            bitcnt <= 0;
            first_byte <= 1;
            reading <= 0;
            slave_sda_low <= 0;
        end else if (scl_q && scl_line && !sda_q && sda_line) begin
            // STOP: SDA rises while SCL is high
            if (in_tx) begin
                // (the SCL rise of the STOP itself counts as one clock)
                if (bitcnt > 1) $display("# STOP inside a byte");
                print_transaction;
                last_stop = cycle;
            end
            in_tx <= 0;
            reading <= 0;
            slave_sda_low <= 0;
        end else if (in_tx && !scl_q && scl_line) begin
            // SCL rising edge: a data bit (bitcnt 0..7) or the acknowledge bit (bitcnt 8)
            if (rise1 < 0) rise1 = cycle;
            else if (rise2 < 0) rise2 = cycle;
            if (bitcnt < 8) begin
                shreg <= {shreg[6:0], sda_line};
                bitcnt <= bitcnt + 1;
            end else begin
                record_byte(shreg, sda_line);
                if (first_byte) begin
                    reading <= shreg[0];
                    if (shreg[0]) tx_lo = 0;
                    else begin
                        wr_have_ptr <= 0;
                        wr_lo <= 0;
                    end
                end else if (reading) begin
                    // the master's acknowledge was recorded with the byte
                end else if (!wr_have_ptr) begin
                    reg_ptr = shreg;
                    wr_have_ptr <= 1;
                end else if (!wr_lo) begin
                    wr_hi <= shreg;
                    wr_lo <= 1;
                end else begin
                    regfile[reg_ptr] = {wr_hi, shreg};
                    reg_ptr = reg_ptr + 1;
                    wr_lo <= 0;
                end
                first_byte <= 0;
                bitcnt <= 0;
            end
        end else if (in_tx && scl_q && !scl_line) begin
            // SCL falling edge: the slave changes what it drives
            if (bitcnt == 8) begin
                // the acknowledge clock follows: acknowledge a byte the master sent (address
                // or data); release SDA for the master's acknowledge of a byte we sent
                slave_sda_low <= !reading;
            end else if (bitcnt == 0) begin
                // the acknowledge clock is over: in a read, send the next byte unless the
                // master did not acknowledge the last one
                if (reading && !last_nack) begin
                    load_tx;
                    slave_sda_low <= !tx_byte[7];
                end else slave_sda_low <= 0;
            end else if (reading) begin
                slave_sda_low <= !tx_byte[7 - bitcnt];
            end
        end
    end

    // ------------------------------------------------------------------ trace player
    // Cycles between a frame sync and its `n` line.
    localparam SYNC_SETTLE = 8;

    // The I²C bit engine's timing is real: the trace gives each frame its cycles itself.
    task drain;
        begin
        end
    endtask

    task sync;
        begin
            @(posedge mclk) begin frame_sync <= 1; frame <= frame + 1; end
            @(posedge mclk) frame_sync <= 0;
            repeat (SYNC_SETTLE) @(posedge mclk);
            $display("n %0d %x", frame, dut.frame_num);
        end
    endtask

    `include "trace_player.vh"

    initial begin
        if (!$test$plusargs("noinit")) init_fpga;
        timing = $test$plusargs("timing");
        if ($value$plusargs("frame0=%h", frame0)) frame_num_seq = frame0;
        if ($value$plusargs("fnlat=%d", fnlat)) begin
            if (fnlat < 1 || fnlat > 8) begin
                $display("# +fnlat must be 1..8");
                $finish;
            end
        end
        if ($value$plusargs("eof_after=%d", eof_after))
            $display("# eof_mclk pulses %0d cycles after each frame sync", eof_after);
        open_trace;
        repeat (4) @(posedge mclk);
        mrst <= 0;
        repeat (16) @(posedge mclk);
        $display("n %0d %x", frame, dut.frame_num);
        play_trace;
        repeat (16) @(posedge mclk);
        $display("# end: frame_num=%x frame_num_seq=%x", dut.frame_num, frame_num_seq);
        if (in_tx) $display("# transaction still open at the end (START at cycle %0d)", t_start);
        if (dut.busy) $display("# the block is still busy at the end");
        if (contention) $display("# SDA driven high by the master while the slave pulled it low: %0d cycles", contention);
        $display("end");
        $finish;
    end
endmodule
